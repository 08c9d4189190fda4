"""Stiffness policies: the parameters (:class:`StiffnessPolicy`), their compiled layout and
the compiled policy loop that :class:`dualarm.monitor.CollisionMonitor` runs.

Policies (``POLICIES``), all with ``k_safe`` = 100 N/m and ``k_stiff`` = 3000 N/m by default:

``"paper"``
    The paper's switch: K = k_stiff while dc < df, else k_safe. The stiffness jumps in one
    tick.
``"hysteresis"``
    Detection starts when dc < df and ends only when dc > df + ``band``, so sensor noise at
    dc ~ df does not toggle the stiffness every cycle.
``"smooth"``
    The target stiffness rises from k_safe at dc = df + ``width`` to k_stiff at dc = df
    (a smoothstep in dc), and the commanded stiffness follows the target at most ``rate``
    N/m per second. An instant jump of 2900 N/m at a displacement dx makes the spring force
    jump by 2900 dx in one cycle; ramping before df keeps the force continuous while still
    reaching k_stiff at df for approach speeds below ``rate * width / (k_stiff - k_safe)``.
    A fault is not ramped: the fail-safe stiffness applies at once.
``"speed-aware"``
    The hysteresis switch on a threshold that grows with the closing speed v (m/s, > 0
    when approaching) of the closest pair, in the form of ISO/TS 15066 speed-and-separation
    monitoring::

        df_eff = df + reaction_time * v + v**2 / (2 * brake_decel) + margin

    ``df`` the system's threshold (the paper's 0.2 m, which already holds the arms'
    protective separation); ``reaction_time`` T_r = 0.1 s (monitor tick, communication and
    the controllers' reaction: the distance covered before anything happens);
    ``v**2 / (2 brake_decel)`` the stopping distance S_s with ``brake_decel`` = 2 m/s^2
    (a modelling choice for the stiffened arms against a pushing tester, not KUKA's
    braking figure; set it from the robots' measured stopping); ``margin`` C = 0 m
    (measurement uncertainty; dc's own conservatism is in the radii). v comes from the
    witness points and the joint velocities (:func:`dualarm.monitor.closing_speed`) when
    they are given, else from the fall of dc since the previous tick.
``"repulsion"``
    The paper's switch plus a Cartesian force on each arm along the witness direction
    u = (left point - right point) / d (left arm +F u, right arm -F u), applied by the
    controller at the witness point::

        F = clip(s(x) * (rep_force + rep_damping * v), 0, rep_force),
        x = (rep_distance - dc) / (rep_distance - rep_full),  s = smoothstep(clip(x, 0, 1))

    zero at dc >= ``rep_distance`` (0.30 m), full ``rep_force`` (100 N) at ``rep_full``
    (0.05 m), damping ``rep_damping`` (200 N s/m) on the closing speed (more force while
    approaching, less while separating, never pulling), and the force vector changes by
    at most ``rep_rate`` (2000 N/s) per second from zero, so it is continuous in time even
    when the closest pair changes.
``"stop"``
    The paper's switch plus a protective stop: when dc < ``stop_distance`` (0.10 m) or a
    joint torque saturates (``saturated=True``) while dc keeps falling (closing speed above
    ``stop_speed``, 5 mm/s), the state is ``"stop"`` with K = k_stiff: the robots must hold
    (joint velocity to zero at their braking deceleration). The stop lasts at least
    ``hold_time`` (1 s) and ends when dc no longer falls; it then reads ``"detected"``.
``"combined"``
    All of them: the smooth stiffness ramp on the speed-aware threshold (with hysteresis),
    the repulsion force and the protective stop.

Each policy is a set of **features** (:data:`FEATURES`: ``hysteresis``, ``smooth``,
``speed_aware``, ``repulsion``, ``stop``), each feature a small compiled helper; the loop
(:func:`policy_kernel`) reads the parameters by name from one record of
:data:`PARAMS_DTYPE` and carries its state between calls in one record of
:data:`CARRY_DTYPE`.

**The fault hold** (``fault_hold`` s, a parameter of the monitor, 0 by default for the
library; the commands default to :data:`DEFAULT_FAULT_HOLD`): after a fault clears, the
monitor keeps the fault state and the stiff command until ``fault_hold`` s have passed
since the first tick without the fault (measured on the ticks' own times, so a replay and
the simulation hold exactly as the live run). Those ticks report ``state = "fault"``, the
reason of the fault being held and ``held = True``; d, dc, the threshold and the repulsion
are computed as usual. A new fault during the hold restarts it when that fault clears.
The release tick and every tick after it are judged normally (a hysteresis or a smooth
ramp starts from the stiff value, as after any fault). So a stiff command caused by a
fault lasts at least ``fault_hold`` s, whatever the faults do: the command cannot change
from stiff to compliant and back faster than that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dualarm.names import FAULTS, POLICIES, STATES

__all__ = ["CARRY_DTYPE", "DEFAULT_FAULT_HOLD", "FEATURES", "PARAMS_DTYPE", "PolicyOutput",
           "StiffnessPolicy", "new_carry", "new_step_work", "policy_kernel", "policy_step",
           "record_bytes", "run_policy"]

#: The fault hold of the commands (``dualarm monitor``, ``ros2``, ``replay``, ``analyze``;
#: ``[service] fault_hold``, ``--fault-hold``), s. See docs/reference/protocol.md, *Under load*.
DEFAULT_FAULT_HOLD = 0.25

#: What each policy does, as feature flags (the fields of :data:`PARAMS_DTYPE` of the
#: same names).
FEATURES: dict[str, frozenset[str]] = {
    "paper": frozenset(),
    "hysteresis": frozenset({"hysteresis"}),
    "smooth": frozenset({"smooth"}),
    "speed-aware": frozenset({"hysteresis", "speed_aware"}),
    "repulsion": frozenset({"repulsion"}),
    "stop": frozenset({"stop"}),
    "combined": frozenset({"hysteresis", "smooth", "speed_aware", "repulsion", "stop"}),
}
_FEATURE_NAMES = ("hysteresis", "smooth", "speed_aware", "repulsion", "stop")

#: The numeric parameters of :class:`StiffnessPolicy` (the ``[monitor]`` keys but ``policy``).
_FLOAT_FIELDS = ("k_safe", "k_stiff", "band", "width", "rate", "reaction_time",
                 "brake_decel", "margin", "rep_distance", "rep_full", "rep_force",
                 "rep_damping", "rep_rate", "stop_distance", "hold_time", "stop_speed")

#: The compiled loop's parameters, one record: the feature flags, the policy's numbers,
#: ``df`` (the system's threshold, m) and ``fault_hold`` (s).
PARAMS_DTYPE = np.dtype([*((f, np.bool_) for f in _FEATURE_NAMES),
                         *((f, np.float64) for f in _FLOAT_FIELDS),
                         ("df", np.float64), ("fault_hold", np.float64)], align=True)

#: The loop's state carried from tick to tick, one record: ``detected`` (the hysteresis
#: memory), ``stiffness`` (last commanded K, N/m; NaN before the first tick), ``dc_prev``
#: (m, NaN: unknown), ``force`` (3,) N (repulsion on the left arm), ``t_stop`` (s in the
#: protective stop, NaN: not stopped), ``in_fault`` (the last tick was a fault),
#: ``t_hold`` (s since the fault cleared while the fault hold runs, NaN: no hold) and
#: ``held_fault`` (the code of the fault being held).
CARRY_DTYPE = np.dtype([("detected", np.bool_), ("stiffness", np.float64),
                        ("dc_prev", np.float64), ("force_x", np.float64),
                        ("force_y", np.float64), ("force_z", np.float64),
                        ("t_stop", np.float64), ("in_fault", np.bool_),
                        ("t_hold", np.float64), ("held_fault", np.int64)], align=True)

_SAFE = STATES.index("safe")
_DETECTED = STATES.index("detected")
_FAULT = STATES.index("fault")
_STOP = STATES.index("stop")
#: fault codes with known geometry (out-of-limit angles: finite, dc and witness points known)
_LIMIT_LEFT = FAULTS.index("limit_left")
_LIMIT_RIGHT = FAULTS.index("limit_right")


@dataclass(frozen=True)
class StiffnessPolicy:
    """How the monitor's commands (stiffness, threshold, repulsion, stop) follow dc.

    Attributes
    ----------
    kind : one of POLICIES
    k_safe, k_stiff : float, N/m
        Stiffness per axis when far / when detected (paper: 100 and 3000).
    band : float, m
        Hysteresis band above df ("hysteresis", "speed-aware", "combined").
    width : float, m
        Ramp width above df ("smooth", "combined").
    rate : float, N/m/s
        Largest change of the commanded stiffness per second ("smooth", "combined").
    reaction_time : float, s
        T_r of the speed-aware threshold: time from a measurement to the robots' reaction
        (monitor tick + communication + controller), default 0.1 s.
    brake_decel : float, m/s^2
        Deceleration a of the closing motion once the robots react; the stopping distance
        is v^2 / (2 a), default 2.0 m/s^2.
    margin : float, m
        Extra distance added to the speed-aware threshold (C in ISO/TS 15066), default 0.
    rep_distance, rep_full : float, m
        Repulsion starts at dc = rep_distance (0.30 m) and reaches ``rep_force`` at
        dc = rep_full (0.05 m).
    rep_force : float, N
        Largest repulsion force on each arm (default 100 N).
    rep_damping : float, N s/m
        Damping of the closing speed along the witness direction (default 200 N s/m).
    rep_rate : float, N/s
        Largest change of the repulsion force vector per second (default 2000 N/s).
    stop_distance : float, m
        Protective stop when dc falls below it while closing (default 0.10 m).
    hold_time : float, s
        Shortest time a protective stop is held (default 1.0 s).
    stop_speed : float, m/s
        dc counts as "falling" when the closing speed exceeds this (default 0.005 m/s).
    """

    kind: str = "paper"
    k_safe: float = 100.0
    k_stiff: float = 3000.0
    band: float = 0.02
    width: float = 0.05
    rate: float = 30000.0
    reaction_time: float = 0.1
    brake_decel: float = 2.0
    margin: float = 0.0
    rep_distance: float = 0.30
    rep_full: float = 0.05
    rep_force: float = 100.0
    rep_damping: float = 200.0
    rep_rate: float = 2000.0
    stop_distance: float = 0.10
    hold_time: float = 1.0
    stop_speed: float = 0.005

    def __post_init__(self) -> None:
        if self.kind not in POLICIES:
            raise ValueError(f"Expected policy `kind` to be one of {POLICIES}, got {self.kind!r}")
        for name in _FLOAT_FIELDS:
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                    or v < 0):
                raise ValueError(f"Expected policy `{name}` to be a finite number >= 0, "
                                 f"got {v!r}")
        if self.k_stiff < self.k_safe:
            raise ValueError(f"Expected `k_stiff` >= `k_safe`, got {self.k_stiff} < "
                             f"{self.k_safe}")
        if self.kind in ("smooth", "combined") and (self.width <= 0 or self.rate <= 0):
            raise ValueError(f"the {self.kind} policy needs `width` > 0 and `rate` > 0")
        if self.brake_decel <= 0:
            raise ValueError("Expected policy `brake_decel` > 0 m/s^2")
        if self.rep_distance <= self.rep_full:
            raise ValueError(f"Expected `rep_distance` > `rep_full`, got {self.rep_distance} "
                             f"<= {self.rep_full}")

    @classmethod
    def from_dict(cls, d: dict) -> StiffnessPolicy:
        """From a config table (e.g. ``[monitor]`` with ``policy = "smooth"``)."""
        d = dict(d)
        if "policy" in d:
            d["kind"] = d.pop("policy")
        allowed = {"kind", *_FLOAT_FIELDS}
        extra = sorted(set(d) - allowed)
        if extra:
            raise ValueError(f"unknown key(s) {extra} in [monitor]; expected some of "
                             f"{sorted(allowed | {'policy'})}")
        return cls(**d)

    @property
    def features(self) -> frozenset[str]:
        """The features of this policy (:data:`FEATURES`)."""
        return FEATURES[self.kind]

    def threshold(self, df: float, closing_speed: float) -> float:
        """The speed-aware threshold, m (ISO/TS 15066 speed-and-separation form).

        ``df + reaction_time * v + v**2 / (2 * brake_decel) + margin`` with
        v = max(closing_speed, 0) m/s; for policies without it: df.
        """
        if "speed_aware" not in self.features:
            return float(df)
        v = max(float(closing_speed), 0.0)
        return float(df + self.reaction_time * v + v * v / (2.0 * self.brake_decel)
                     + self.margin)

    def params(self, threshold: float, *, fault_hold: float = 0.0) -> np.ndarray:
        """The compiled loop's parameters: a record of :data:`PARAMS_DTYPE`.

        ``threshold``: the system's df, m; ``fault_hold``: s (see the module docstring).
        """
        fault_hold = _check_fault_hold(fault_hold)
        rec = np.zeros(1, dtype=PARAMS_DTYPE)
        feats = self.features
        for f in _FEATURE_NAMES:
            rec[f] = f in feats
        for f in _FLOAT_FIELDS:
            rec[f] = getattr(self, f)
        rec["df"] = threshold
        rec["fault_hold"] = fault_hold
        return rec[0]

    def _vector(self, threshold: float) -> np.ndarray:
        """:meth:`params` without a fault hold (the tests' name for it)."""
        return self.params(threshold)


def _check_fault_hold(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"Expected `fault_hold` to be a finite number >= 0 (s), got {v!r}")
    return float(v)


def new_carry() -> np.ndarray:
    """The loop's state before the first tick: a (1,) array of :data:`CARRY_DTYPE`."""
    c = np.zeros(1, dtype=CARRY_DTYPE)
    c["stiffness"] = np.nan  # no previous stiffness
    c["dc_prev"] = np.nan    # no previous dc
    c["t_stop"] = np.nan     # not stopped
    c["t_hold"] = np.nan     # no fault hold
    return c


# -- the features, one compiled helper each -----------------------------------------------------
@njit(cache=True, error_model="numpy")
def _speed_threshold(p, vc):
    """speed-aware: df + T_r v + v^2 / (2 a) + C with v = max(vc, 0), m."""
    v = max(vc, 0.0)
    return p.df + p.reaction_time * v + v * v / (2.0 * p.brake_decel) + p.margin


@njit(cache=True, error_model="numpy")
def _detect(p, detected, c, dfe):
    """paper / hysteresis: detected after this tick."""
    if p.hysteresis and detected:
        return not (c > dfe + p.band)
    return c < dfe


@njit(cache=True, error_model="numpy")
def _smooth_target(p, c, dfe):
    """smooth: smoothstep from dfe + width (k_safe) to dfe (k_stiff), N/m."""
    x = (dfe + p.width - c) / p.width
    if x <= 0.0:
        return p.k_safe
    if x >= 1.0:
        return p.k_stiff
    # x just below 1 can round the smoothstep one ulp above k_stiff: never command more
    return min(p.k_safe + (p.k_stiff - p.k_safe) * x * x * (3.0 - 2.0 * x), p.k_stiff)


@njit(cache=True, error_model="numpy")
def _ramp(p, target, k_prev, h):
    """smooth: the commanded stiffness follows the target at most ``rate`` N/m/s."""
    step = p.rate * h
    if target > k_prev + step:
        return k_prev + step
    if target < k_prev - step:
        return k_prev - step
    return target


@njit(cache=True, error_model="numpy")
def _stop_timer(p, t_stop, vc, c, saturated, h):
    """stop: time in the protective stop after this tick, s (NaN: not stopped)."""
    falling = vc > p.stop_speed
    if math.isfinite(t_stop):
        t_stop += h
        if t_stop >= p.hold_time and not falling:
            t_stop = math.nan
    elif falling and (c < p.stop_distance or saturated):
        t_stop = 0.0
    return t_stop


@njit(cache=True, error_model="numpy")
def _repulsion_target(p, c, vc, ux, uy, uz):
    """repulsion: the target force on the left arm along u, N."""
    x = (p.rep_distance - c) / (p.rep_distance - p.rep_full)
    if x > 0.0:
        s = 1.0 if x >= 1.0 else x * x * (3.0 - 2.0 * x)
        mag = s * (p.rep_force + p.rep_damping * vc)
        mag = min(max(mag, 0.0), p.rep_force)
        return mag * ux, mag * uy, mag * uz
    return 0.0, 0.0, 0.0


@njit(cache=True, error_model="numpy")
def _fault_hold(p, in_fault, t_hold, h):
    """The fault hold on a tick without a fault: (held, s since the fault cleared or NaN)."""
    t = 0.0 if in_fault else t_hold + h
    if t < p.fault_hold:
        return True, t
    return False, math.nan


@njit(cache=True, error_model="numpy")
def _judge(p, detected, t_stop, c, dfe, vc, saturated, h):
    """A tick whose input is judged (no fault, not held): (state, detected, target K N/m,
    time in the protective stop s or NaN)."""
    detected = _detect(p, detected, c, dfe)
    state = _DETECTED if detected else _SAFE
    if p.smooth:
        target = _smooth_target(p, c, dfe)
    else:
        target = p.k_stiff if detected else p.k_safe
    if p.stop:
        t_stop = _stop_timer(p, t_stop, vc, c, saturated, h)
        if math.isfinite(t_stop):
            state = _STOP
            detected = True
            target = p.k_stiff
    return state, detected, target, t_stop


@njit(cache=True, error_model="numpy")
def _closing_speed(vq, dc_prev, c, h):
    """Closing speed of the closest pair, m/s (> 0 when approaching): from the joint
    velocities when known, else the rate of fall of dc, else 0."""
    if math.isfinite(vq):
        return vq
    if math.isfinite(dc_prev) and h > 0.0:
        return (dc_prev - c) / h
    return 0.0


@njit(cache=True, error_model="numpy")
def _follow_force(p, fx, fy, fz, tx, ty, tz, h):
    """The repulsion force moves toward its target at most rep_rate N/s: the new force, N."""
    ex = tx - fx
    ey = ty - fy
    ez = tz - fz
    e = math.sqrt(ex * ex + ey * ey + ez * ez)
    lim = p.rep_rate * h
    if e > lim:
        sc = lim / e
        ex *= sc
        ey *= sc
        ez *= sc
    return fx + ex, fy + ey, fz + ez


@njit(cache=True, error_model="numpy")
def policy_kernel(p, dt, dc, fault, vq, sat, u, carry, state_out, k_out, f_out, df_out,
                  fault_out, held_out):
    """Run the policy over n ticks (one compiled loop for step and run).

    p: a record of PARAMS_DTYPE (StiffnessPolicy.params); dt, dc: (n,) s, m; fault: (n,)
    int fault code (0 = none); vq: (n,) closing speed of the closest pair from the joint
    velocities, m/s (NaN: unknown, then the rate of fall of dc is used); dc, vq and u are
    used on a tick without fault and on a joint-limit fault (fault code limit_left /
    limit_right: the geometry is known), ignored on any other fault; sat: (n,) int, 1 = a
    torque limit saturated; u: (n, 3) unit witness direction left point - right point
    (NaN: unknown); carry: (1,) array of CARRY_DTYPE, updated in place. Writes state_out
    (n,) int (index into STATES), k_out (n,) N/m, f_out (n, 3) N (repulsion on the left
    arm; the right arm gets -f), df_out (n,) m (threshold in effect), fault_out (n,) int
    (the reported fault code: the input's, or the held fault's during the fault hold) and
    held_out (n,) bool (the tick is in the fault hold).
    """
    cr = carry[0]
    detected = cr.detected
    k_prev = cr.stiffness
    dc_prev = cr.dc_prev
    fx = cr.force_x
    fy = cr.force_y
    fz = cr.force_z
    t_stop = cr.t_stop
    in_fault = cr.in_fault
    t_hold = cr.t_hold
    held_fault = cr.held_fault
    for i in range(dc.shape[0]):
        c = dc[i]
        h = max(dt[i], 0.0)
        ok = fault[i] == 0 and math.isfinite(c)
        # the geometry is known: no fault, or a joint-limit fault (the angles are finite,
        # the kernel still computed dc and the witness points)
        geo = math.isfinite(c) and (ok or fault[i] == _LIMIT_LEFT or fault[i] == _LIMIT_RIGHT)
        vc = _closing_speed(vq[i], dc_prev, c, h) if geo else 0.0
        dfe = _speed_threshold(p, vc) if p.speed_aware else p.df
        df_out[i] = dfe
        held = False
        if ok and (in_fault or math.isfinite(t_hold)):
            held, t_hold = _fault_hold(p, in_fault, t_hold, h)
            in_fault = False
        fault_out[i] = fault[i]
        if not ok:
            state_out[i] = _FAULT
            detected = True  # after a fault, release only by the normal rule
            t_stop = math.nan
            target = p.k_stiff
            in_fault = True
            t_hold = math.nan
            held_fault = fault[i]
        elif held:  # the fault hold: the fault state, stiff, the held fault's reason
            state_out[i] = _FAULT
            fault_out[i] = held_fault
            detected = True
            t_stop = math.nan
            target = p.k_stiff
        else:
            state_out[i], detected, target, t_stop = _judge(p, detected, t_stop, c, dfe, vc,
                                                            sat[i] != 0, h)
        held_out[i] = held
        # repulsion: whenever the geometry is known, also during a joint-limit fault and
        # the fault hold (the state stays "fault", never "safe")
        tx = 0.0
        ty = 0.0
        tz = 0.0
        if p.repulsion and geo and math.isfinite(u[i, 0]) and math.isfinite(u[i, 1]) \
                and math.isfinite(u[i, 2]):
            tx, ty, tz = _repulsion_target(p, c, vc, u[i, 0], u[i, 1], u[i, 2])
        if p.smooth and math.isfinite(k_prev) and state_out[i] != _FAULT:
            target = _ramp(p, target, k_prev, h)
        k_out[i] = target
        k_prev = target
        # the repulsion force follows its target at most rep_rate N/s (from zero)
        fx, fy, fz = _follow_force(p, fx, fy, fz, tx, ty, tz, h)
        f_out[i, 0] = fx
        f_out[i, 1] = fy
        f_out[i, 2] = fz
        dc_prev = c if geo else math.nan
    cr.detected = detected
    cr.stiffness = k_prev
    cr.dc_prev = dc_prev
    cr.force_x = fx
    cr.force_y = fy
    cr.force_z = fz
    cr.t_stop = t_stop
    cr.in_fault = in_fault
    cr.t_hold = t_hold
    cr.held_fault = held_fault


def record_bytes(rec) -> np.ndarray:
    """The bytes of a record (a :meth:`StiffnessPolicy.params` record, or the (1,) carry of
    :func:`new_carry`) as a (itemsize,) uint8 array, for :func:`policy_step`: a copy for a
    params record, a view (sharing memory) of a carry array."""
    if isinstance(rec, np.ndarray):
        return rec.view(np.uint8).reshape(-1)
    arr = np.empty(1, dtype=rec.dtype)
    arr[0] = rec
    return arr.view(np.uint8).reshape(-1)


def new_step_work() -> tuple[np.ndarray, np.ndarray]:
    """The scratch of :func:`policy_step`: a (11,) float64 and a (4,) int64 array."""
    return np.zeros(11), np.zeros(4, dtype=np.int64)


@njit(cache=True, error_model="numpy")
def policy_step(p_bytes, carry_bytes, work_f, work_i, dt, dc, fault, vq, saturated, ux, uy,
                uz):
    """One tick of :func:`policy_kernel` (the monitor's step): the same compiled loop on one
    tick, its inputs as numbers and its outputs returned, without allocating arrays.

    p_bytes: the params record as bytes (:func:`record_bytes` of
    :meth:`StiffnessPolicy.params`); carry_bytes: the carry's bytes (:func:`record_bytes`
    of :func:`new_carry`, a view: the carry is updated in place); work_f, work_i:
    :func:`new_step_work`; dt s, dc m, fault (int code), vq m/s (closing speed, NaN:
    unknown), saturated (int, 1: a torque limit saturated), ux, uy, uz (unit witness
    direction, NaN: unknown), as :func:`policy_kernel` takes them for one tick.

    Returns (state code, stiffness N/m, force x, y, z N on the left arm, threshold m,
    reported fault code, held).
    """
    p = p_bytes.view(PARAMS_DTYPE)[0]
    carry = carry_bytes.view(CARRY_DTYPE)
    w = work_f
    wi = work_i
    w[0] = dt
    w[1] = dc
    w[2] = vq
    w[3] = ux
    w[4] = uy
    w[5] = uz
    wi[0] = fault
    wi[1] = saturated
    held = np.empty(1, dtype=np.bool_)
    policy_kernel(p, w[0:1], w[1:2], wi[0:1], w[2:3], wi[1:2], w[3:6].reshape((1, 3)), carry,
                  wi[2:3], w[6:7], w[7:10].reshape((1, 3)), w[10:11], wi[3:4], held)
    return wi[2], w[6], w[7], w[8], w[9], w[10], wi[3], held[0]


@dataclass(frozen=True)
class PolicyOutput:
    """The policy over n ticks: state (n,) int (index into STATES), stiffness (n,) N/m,
    force (n, 3) N (on the left arm), threshold (n,) m, fault (n,) int (index into FAULTS)
    and held (n,) bool (the tick is in the fault hold)."""

    state: np.ndarray
    stiffness: np.ndarray
    force: np.ndarray
    threshold: np.ndarray
    fault: np.ndarray
    held: np.ndarray


def run_policy(params, dt, dc, fault, carry=None, vq=None, sat=None, u=None) -> PolicyOutput:
    """:func:`policy_kernel` on arrays (NumPy in, NumPy out).

    ``params``: :meth:`StiffnessPolicy.params`; dt, dc (n,) s, m; fault (n,) int codes;
    ``carry`` (:func:`new_carry`) is updated in place when given; vq (n,) m/s, sat (n,)
    int and u (n, 3) are optional (unknown, not saturated, unknown).
    """
    n = dc.shape[0]
    carry = new_carry() if carry is None else carry
    vq = np.full(n, np.nan) if vq is None else np.ascontiguousarray(vq, dtype=np.float64)
    sat = np.zeros(n, np.int64) if sat is None else np.ascontiguousarray(sat, dtype=np.int64)
    u = np.full((n, 3), np.nan) if u is None else np.ascontiguousarray(u, dtype=np.float64)
    out = PolicyOutput(np.empty(n, dtype=np.int64), np.empty(n), np.empty((n, 3)),
                       np.empty(n), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.bool_))
    policy_kernel(params, np.ascontiguousarray(dt, dtype=np.float64),
                  np.ascontiguousarray(dc, dtype=np.float64),
                  np.ascontiguousarray(fault, dtype=np.int64), vq, sat, u, carry, out.state,
                  out.stiffness, out.force, out.threshold, out.fault, out.held)
    return out
