"""CollisionMonitor: dc against df every tick, a state, and the commanded response.

States (``STATES``): ``"safe"`` (dc >= df, or released by the policy), ``"detected"``
(dc < df: stiffen), ``"fault"`` (the input could not be judged: NaN, out-of-limit joints,
a missing arm, a wrong shape or type, time not increasing, a fault reported upstream),
``"stop"`` (a protective stop: the robots must hold, see below). A fault always commands
the stiff value and is never reported as safe. The repulsion force on a fault depends on
whether the geometry is known:

- *joint-limit fault* (``limit_left``/``limit_right``: finite angles beyond a limit; the
  distance kernel still computes d, dc and the witness points, and ``TickResult`` reports
  them): the repulsion keeps being computed from that geometry with the same law, rate
  limit and bound as without a fault (the arm is where it should not be: dropping the
  protection there would remove it when it is needed most); the closing speed and the
  speed-aware threshold are computed as usual too;
- *geometry unknown* (non-finite angles, a missing or malformed arm, a time fault, a
  fault reported upstream such as ``stale_left``, an internal error): the force ramps to
  zero at the rate limit ``rep_rate`` (its direction is unknown; never a jump).

A fault ends a protective stop (the state is ``"fault"``). When several faults apply to one
tick the reason is the first of:
upstream, missing/shape, time, non-finite / out-of-limit angles (the same in ``step`` and
``run``); an unknown upstream reason or any unforeseen error is reported as ``"internal"``.

Policies (``POLICIES``), all with ``k_safe`` = 100 N/m and ``k_stiff`` = 3000 N/m by default:

``"paper"``
    The seed paper: K = k_stiff while dc < df, else k_safe. The stiffness jumps in one tick.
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
    braking figure; set it from the robots' measured stopping); ``margin`` C = 0 m (measurement
    uncertainty; dc's own conservatism is in the radii). v comes from the witness points
    and the joint velocities (:func:`closing_speed`) when ``qdot_left``/``qdot_right`` are
    given, else from the fall of dc since the previous tick.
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

The monitor computes commands; it does not move the robots. It runs beside, never instead
of, each robot's certified safety functions (on the LBR iiwa: the Sunrise safety
configuration, e.g. Cartesian velocity and workspace monitoring and collision detection
from the joint torques).

The policy logic is one compiled loop (``_policy_run``) used both tick by tick
(:meth:`CollisionMonitor.step`) and over whole recordings (:meth:`CollisionMonitor.run`),
so a replayed log and a live run give identical results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from dualarm.distance.system import DualArmSystem, SystemKernel
from dualarm.names import FAULTS, POLICIES, STATES

__all__ = [
    "FAULTS",
    "POLICIES",
    "STATES",
    "CollisionMonitor",
    "MonitorTrace",
    "StiffnessPolicy",
    "TickResult",
    "closing_speed",
]

_FAULT_CODE = {name: i for i, name in enumerate(FAULTS)}
_F64 = np.dtype(np.float64)
# kernel status (SystemKernel.STATUS_*) -> fault code
_STATUS_TO_FAULT = np.array([0, 1, 2, 3, 4], dtype=np.int64)
#: fault codes with known geometry (out-of-limit angles: finite, dc and witness points known)
_LIMIT_LEFT = _FAULT_CODE["limit_left"]
_LIMIT_RIGHT = _FAULT_CODE["limit_right"]
_GEOMETRY_FAULTS = (_LIMIT_LEFT, _LIMIT_RIGHT)
_KIND = {name: i for i, name in enumerate(POLICIES)}
_FLOAT_FIELDS = ("k_safe", "k_stiff", "band", "width", "rate", "reaction_time",
                 "brake_decel", "margin", "rep_distance", "rep_full", "rep_force",
                 "rep_damping", "rep_rate", "stop_distance", "hold_time", "stop_speed")
#: length of the policy kernel's carried state (see _policy_kernel)
_CARRY = 9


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

    def threshold(self, df: float, closing_speed: float) -> float:
        """The speed-aware threshold, m (ISO/TS 15066 speed-and-separation form).

        ``df + reaction_time * v + v**2 / (2 * brake_decel) + margin`` with
        v = max(closing_speed, 0) m/s; for policies without it: df.
        """
        if self.kind not in ("speed-aware", "combined"):
            return float(df)
        v = max(float(closing_speed), 0.0)
        return float(df + self.reaction_time * v + v * v / (2.0 * self.brake_decel)
                     + self.margin)

    def _vector(self, threshold: float) -> np.ndarray:
        return np.array([_KIND[self.kind], self.k_safe, self.k_stiff, self.band, self.width,
                         self.rate, threshold, self.reaction_time, self.brake_decel,
                         self.margin, self.rep_distance, self.rep_full, self.rep_force,
                         self.rep_damping, self.rep_rate, self.stop_distance,
                         self.hold_time, self.stop_speed], dtype=np.float64)


def _new_carry() -> np.ndarray:
    c = np.zeros(_CARRY)
    c[1] = np.nan  # no previous stiffness
    c[2] = np.nan  # no previous dc
    c[6] = np.nan  # not stopped
    return c


@njit(cache=True, error_model="numpy")
def _policy_kernel(pv, dt, dc, fault, vq, sat, u, carry, state_out, k_out, f_out, df_out):
    """Run the policy over n ticks (one compiled loop for step and run).

    pv: policy vector (StiffnessPolicy._vector); dt, dc: (n,) s, m; fault: (n,) int (0 =
    none); vq: (n,) closing speed of the closest pair from the joint velocities, m/s (NaN:
    unknown, then the rate of fall of dc is used); dc, vq and u are used on a tick without
    fault and on a joint-limit fault (fault code limit_left/limit_right: the geometry is
    known), ignored on any other fault; sat: (n,) int, 1 = a torque limit
    saturated; u: (n, 3) unit witness direction left point - right point (NaN: unknown);
    carry (_CARRY,): [detected, K, previous dc, F_x, F_y, F_z, time in stop (NaN: not
    stopped), spare, spare], updated in place. Writes state_out (n,) int (index into
    STATES), k_out (n,) N/m, f_out (n, 3) N (repulsion on the left arm; the right arm gets
    -f), df_out (n,) m (threshold in effect).
    """
    kind = int(pv[0])
    k_safe = pv[1]
    k_stiff = pv[2]
    band = pv[3]
    width = pv[4]
    rate = pv[5]
    df = pv[6]
    t_react = pv[7]
    decel = pv[8]
    margin = pv[9]
    r_on = pv[10]
    r_full = pv[11]
    r_force = pv[12]
    r_damp = pv[13]
    r_rate = pv[14]
    d_stop = pv[15]
    hold = pv[16]
    v_stop = pv[17]
    use_hyst = kind == 1 or kind == 3 or kind == 6
    use_smooth = kind == 2 or kind == 6
    use_speed = kind == 3 or kind == 6
    use_rep = kind == 4 or kind == 6
    use_stop = kind == 5 or kind == 6
    detected = carry[0] != 0.0
    k_prev = carry[1]
    dc_prev = carry[2]
    fx = carry[3]
    fy = carry[4]
    fz = carry[5]
    t_stop = carry[6]
    for i in range(dc.shape[0]):
        c = dc[i]
        h = max(dt[i], 0.0)
        ok = fault[i] == 0 and math.isfinite(c)
        # the geometry is known: no fault, or a joint-limit fault (the angles are finite,
        # the kernel still computed dc and the witness points)
        geo = math.isfinite(c) and (ok or fault[i] == _LIMIT_LEFT or fault[i] == _LIMIT_RIGHT)
        # closing speed of the closest pair (m/s, > 0 when approaching)
        vc = 0.0
        if geo:
            if math.isfinite(vq[i]):
                vc = vq[i]
            elif math.isfinite(dc_prev) and h > 0.0:
                vc = (dc_prev - c) / h
        dfe = df
        if use_speed:
            v = max(vc, 0.0)
            dfe = df + t_react * v + v * v / (2.0 * decel) + margin
        df_out[i] = dfe
        # repulsion target (N, on the left arm)
        tx = 0.0
        ty = 0.0
        tz = 0.0
        if not ok:
            state_out[i] = 2
            detected = True  # after a fault, release only by the normal rule
            t_stop = math.nan
            target = k_stiff
        else:
            if use_hyst:
                if detected:
                    detected = not (c > dfe + band)
                else:
                    detected = c < dfe
            else:
                detected = c < dfe
            state_out[i] = 1 if detected else 0
            if use_smooth:  # smoothstep from dfe + width (k_safe) to dfe (k_stiff)
                x = (dfe + width - c) / width
                if x <= 0.0:
                    target = k_safe
                elif x >= 1.0:
                    target = k_stiff
                else:
                    target = k_safe + (k_stiff - k_safe) * x * x * (3.0 - 2.0 * x)
            else:
                target = k_stiff if detected else k_safe
            if use_stop:
                falling = vc > v_stop
                if math.isfinite(t_stop):
                    t_stop += h
                    if t_stop >= hold and not falling:
                        t_stop = math.nan
                elif falling and (c < d_stop or sat[i] != 0):
                    t_stop = 0.0
                if math.isfinite(t_stop):
                    state_out[i] = 3
                    detected = True
                    target = k_stiff
        # repulsion: whenever the geometry is known, also during a joint-limit fault (the
        # arm is where it should not be; the state stays "fault", never "safe")
        if use_rep and geo and math.isfinite(u[i, 0]) and math.isfinite(u[i, 1]) \
                and math.isfinite(u[i, 2]):
            x = (r_on - c) / (r_on - r_full)
            if x > 0.0:
                s = 1.0 if x >= 1.0 else x * x * (3.0 - 2.0 * x)
                mag = s * (r_force + r_damp * vc)
                mag = min(max(mag, 0.0), r_force)
                tx = mag * u[i, 0]
                ty = mag * u[i, 1]
                tz = mag * u[i, 2]
        if use_smooth and math.isfinite(k_prev) and state_out[i] != 2:
            step = rate * h
            if target > k_prev + step:
                target = k_prev + step
            elif target < k_prev - step:
                target = k_prev - step
        k_out[i] = target
        k_prev = target
        # the repulsion force follows its target at most r_rate N/s (from zero)
        ex = tx - fx
        ey = ty - fy
        ez = tz - fz
        e = math.sqrt(ex * ex + ey * ey + ez * ez)
        lim = r_rate * h
        if e > lim:
            sc = lim / e
            ex *= sc
            ey *= sc
            ez *= sc
        fx += ex
        fy += ey
        fz += ez
        f_out[i, 0] = fx
        f_out[i, 1] = fy
        f_out[i, 2] = fz
        dc_prev = c if geo else math.nan
    carry[0] = 1.0 if detected else 0.0
    carry[1] = k_prev
    carry[2] = dc_prev
    carry[3] = fx
    carry[4] = fy
    carry[5] = fz
    carry[6] = t_stop


def _policy_run(pv, dt, dc, fault, carry=None, vq=None, sat=None, u=None):
    """The policy kernel on arrays (NumPy in, NumPy out; for run() and the tests).

    Returns (state (n,) int, stiffness (n,) N/m, force_left (n, 3) N, threshold (n,) m);
    ``carry`` (from _new_carry) is updated in place when given.
    """
    n = dc.shape[0]
    carry = _new_carry() if carry is None else carry
    vq = np.full(n, np.nan) if vq is None else np.ascontiguousarray(vq, dtype=np.float64)
    sat = np.zeros(n, np.int64) if sat is None else np.ascontiguousarray(sat, dtype=np.int64)
    u = np.full((n, 3), np.nan) if u is None else np.ascontiguousarray(u, dtype=np.float64)
    state = np.empty(n, dtype=np.int64)
    k = np.empty(n)
    f = np.empty((n, 3))
    df = np.empty(n)
    _policy_kernel(pv, np.ascontiguousarray(dt, dtype=np.float64),
                   np.ascontiguousarray(dc, dtype=np.float64),
                   np.ascontiguousarray(fault, dtype=np.int64), vq, sat, u, carry, state, k,
                   f, df)
    return state, k, f, df


@njit(cache=True)
def _time_check(t, last, bad, dt):
    """Time faults and steps over a recording, continuing from the last good time `last`.

    bad[i]: t[i] is not finite or not after the last good time; dt[i]: t[i] - last good
    time (0 for a bad time or the first tick). Returns the new last good time.
    """
    for i in range(t.shape[0]):
        ti = t[i]
        if not math.isfinite(ti) or (math.isfinite(last) and ti <= last):
            bad[i] = True
            dt[i] = 0.0
        else:
            bad[i] = False
            dt[i] = ti - last if math.isfinite(last) else 0.0
            last = ti
    return last


def closing_speed(system: DualArmSystem, q_left, q_right, qdot_left, qdot_right, pair,
                  left_point, right_point, *, h: float = 1e-6) -> np.ndarray:
    """Closing speed of the closest pair from the joint velocities, m/s (> 0: approaching).

    Each witness point is held at its parameter along its key segment, and its velocity
    is the directional derivative of the key points along qdot (central difference with
    step ``h`` s: ``(K(q + h qdot) - K(q - h qdot)) / 2h`` = J(q) qdot to O(h^2)), through
    :meth:`DualArmSystem.key_points`. The closing speed is ``-u . (v_left - v_right)`` with
    ``u`` the unit witness direction left point - right point (the rate of fall of d).

    Parameters
    ----------
    q_left, q_right, qdot_left, qdot_right : array_like, shape (..., 7), rad and rad/s
    pair : array_like of int, shape (..., 2)
        Closest (left, right) segment.
    left_point, right_point : array_like, shape (..., 3), m, O_base
        Witness points.

    Returns
    -------
    ndarray, shape (...), m/s; NaN where it is unknown (coincident witness points, an
    unknown pair, non-finite input).
    """
    ql = np.asarray(q_left, dtype=np.float64)
    qr = np.asarray(q_right, dtype=np.float64)
    vl = np.asarray(qdot_left, dtype=np.float64)
    vr = np.asarray(qdot_right, dtype=np.float64)
    pair = np.asarray(pair, dtype=np.int64)
    pl = np.asarray(left_point, dtype=np.float64)
    pr = np.asarray(right_point, dtype=np.float64)
    if pl.ndim == 1:  # one tick: the monitor's step (no fancy indexing)
        return np.float64(_closing_speed_one(system, ql, qr, vl, vr, int(pair[0]),
                                             int(pair[1]), pl, pr, h))
    shape = pl.shape[:-1]
    qq_l = np.stack([ql + h * vl, ql - h * vl], axis=-2)
    qq_r = np.stack([qr + h * vr, qr - h * vr], axis=-2)
    with np.errstate(invalid="ignore"):
        bad_q = ~(np.isfinite(qq_l).all(axis=(-1, -2)) & np.isfinite(qq_r).all(axis=(-1, -2)))
        qq_l = np.where(bad_q[..., None, None], 0.0, qq_l)
        qq_r = np.where(bad_q[..., None, None], 0.0, qq_r)
        kl, kr = system.key_points(qq_l, qq_r, check_limits=False)  # (..., 2, 5, 3)
        vel = []
        for kk, sg, p in ((kl, pair[..., 0], pl), (kr, pair[..., 1], pr)):
            si = np.clip(sg, 0, 3)[..., None, None, None]
            a = np.take_along_axis(kk, si, axis=-2)[..., 0, :]  # (..., 2, 3)
            b = np.take_along_axis(kk, si + 1, axis=-2)[..., 0, :]
            vel.append(_point_velocity(a[..., 0, :], a[..., 1, :], b[..., 0, :],
                                       b[..., 1, :], p, h))
        w = pl - pr
        dist = np.sqrt(np.einsum("...i,...i", w, w))
        u = w / np.where(dist > 0, dist, 1.0)[..., None]
        vc = -np.einsum("...i,...i", u, vel[0] - vel[1])
        unknown = (bad_q | ~(dist > 0) | (pair[..., 0] < 0) | (pair[..., 1] < 0)
                   | ~np.isfinite(vc))
    return np.where(unknown, np.nan, vc).reshape(shape)


def _point_velocity(a_p, a_m, b_p, b_m, p, h):
    """Velocity of the point p of segment AB held at its parameter: A, B at q + h qdot
    (a_p, b_p) and q - h qdot (a_m, b_m); the segment at q is their mean (to O(h^2))."""
    a0 = 0.5 * (a_p + a_m)
    ab = 0.5 * (b_p + b_m) - a0
    den = np.einsum("...i,...i", ab, ab)
    tau = np.where(den > 0, np.einsum("...i,...i", p - a0, ab) / np.where(den > 0, den, 1.0),
                   0.0)
    tau = np.clip(tau, 0.0, 1.0)[..., None]
    return ((1.0 - tau) * (a_p - a_m) + tau * (b_p - b_m)) / (2.0 * h)


def _closing_speed_one(system, ql, qr, vl, vr, i, j, pl, pr, h) -> float:
    """closing_speed for one tick, (n_left,) and (n_right,) arrays; NaN when unknown."""
    if i < 0 or j < 0 or i > 3 or j > 3:
        return math.nan
    w = pl - pr
    dist = math.sqrt(float(w @ w))
    if not dist > 0:
        return math.nan
    qq_l = np.empty((2, ql.shape[0]))
    qq_r = np.empty((2, qr.shape[0]))
    qq_l[0] = ql + h * vl
    qq_l[1] = ql - h * vl
    qq_r[0] = qr + h * vr
    qq_r[1] = qr - h * vr
    if not (np.isfinite(qq_l).all() and np.isfinite(qq_r).all()):
        return math.nan
    kl, kr = system.key_points(qq_l, qq_r, check_limits=False)
    v_l = _point_velocity(kl[0, i], kl[1, i], kl[0, i + 1], kl[1, i + 1], pl, h)
    v_r = _point_velocity(kr[0, j], kr[1, j], kr[0, j + 1], kr[1, j + 1], pr, h)
    vc = -float(w @ (v_l - v_r)) / dist
    return vc if math.isfinite(vc) else math.nan


def _direction(left_point, right_point) -> np.ndarray:
    """Unit witness direction left point - right point, shape (..., 3); NaN if unknown."""
    w = np.asarray(left_point, dtype=np.float64) - np.asarray(right_point, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        dist = np.sqrt(np.einsum("...i,...i", w, w))
        return np.where((dist > 0)[..., None], w / dist[..., None], np.nan)


_ZERO3 = (0.0, 0.0, 0.0)


class TickResult(NamedTuple):
    """What the monitor says for one tick (an immutable named tuple).

    Attributes
    ----------
    t : float, s
    distance, clearance : float, m
        d and dc (NaN when they could not be computed).
    pair : tuple[int, int]
        Closest (left, right) segment, (-1, -1) when unknown.
    state : str
        One of STATES ("stop": a protective stop, hold both arms).
    stiffness_left, stiffness_right : float, N/m
        Commanded Cartesian stiffness per axis.
    fault : str
        Reason of a fault ("" when none), one of FAULTS.
    threshold : float, m
        The threshold df in effect (the speed-aware policies raise it).
    force_left, force_right : tuple of 3 floats, N, O_base
        Commanded repulsion force on each arm at its witness point (zero for policies
        without repulsion); force_right = -force_left.
    """

    t: float
    distance: float
    clearance: float
    pair: tuple[int, int]
    state: str
    stiffness_left: float
    stiffness_right: float
    fault: str = ""
    threshold: float = math.nan
    force_left: tuple[float, float, float] = _ZERO3
    force_right: tuple[float, float, float] = _ZERO3

    @property
    def safe(self) -> bool:
        """True only if the state is "safe" (never for a fault)."""
        return self.state == "safe"


def _empty_f(n: int = 0) -> np.ndarray:
    return np.zeros((n, 3))


@dataclass(frozen=True)
class MonitorTrace:
    """The monitor over a recording: arrays of shape (n,) (pair: (n, 2), points and
    forces: (n, 3))."""

    t: np.ndarray
    distance: np.ndarray
    clearance: np.ndarray
    pair: np.ndarray
    state: np.ndarray = field(repr=False)  # int codes into STATES
    stiffness_left: np.ndarray = field(repr=False)
    stiffness_right: np.ndarray = field(repr=False)
    fault: np.ndarray = field(repr=False)  # int codes into FAULTS
    left_point: np.ndarray = field(repr=False)
    right_point: np.ndarray = field(repr=False)
    threshold: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # m
    force_left: np.ndarray = field(default_factory=_empty_f, repr=False)  # N, (n, 3)
    force_right: np.ndarray = field(default_factory=_empty_f, repr=False)  # N, (n, 3)

    @property
    def state_names(self) -> np.ndarray:
        """States as strings, shape (n,)."""
        return np.asarray(STATES, dtype=object)[self.state]

    @property
    def fault_names(self) -> np.ndarray:
        """Fault reasons as strings ("" for none), shape (n,)."""
        return np.asarray(FAULTS, dtype=object)[self.fault]


class CollisionMonitor:
    """Checks dc against df each tick and commands stiffness, repulsion and stops.

    Parameters
    ----------
    system : DualArmSystem
    policy : str or StiffnessPolicy
        A name in POLICIES or a configured StiffnessPolicy.
    check_limits : bool
        Treat out-of-limit joint angles as a fault (default True).

    Notes
    -----
    ``step`` never raises on bad joint data: it returns the fault state with the stiff
    value and the reason. Only a wrong ``system``/``policy`` at construction raises.
    """

    def __init__(self, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
                 check_limits: bool = True) -> None:
        if not isinstance(system, DualArmSystem):
            raise ValueError(f"Expected `system` to be a DualArmSystem, got "
                             f"{type(system).__name__}")
        if isinstance(policy, str):
            policy = StiffnessPolicy(kind=policy)
        if not isinstance(policy, StiffnessPolicy):
            raise ValueError(f"Expected `policy` to be a name in {POLICIES} or a "
                             f"StiffnessPolicy, got {policy!r}")
        self.system = system
        self.policy = policy
        self.check_limits = bool(check_limits)
        self._pv = policy._vector(system.threshold)
        self._kern = system.kernel
        self._cfg = self._kern.single_config(check_limits=self.check_limits)
        self._buf = self._kern.new_buffer()  # scratch of the compiled tick (a monitor is stateful)
        # dt, dc, fault code, closing speed, saturation, direction; state, K, force, df
        self._tick_arrays = (np.empty(1), np.empty(1), np.empty(1, dtype=np.int64),
                             np.empty(1), np.zeros(1, dtype=np.int64), np.empty((1, 3)),
                             np.empty(1, dtype=np.int64), np.empty(1), np.empty((1, 3)),
                             np.empty(1))
        self._needs_speed = policy.kind in ("speed-aware", "repulsion", "stop", "combined")
        self.reset()

    def reset(self) -> None:
        """Forget the previous tick (hysteresis memory, ramp, force, stop, last time)."""
        self._carry = _new_carry()
        self._t_prev = math.nan

    # -- one tick ------------------------------------------------------------------------
    def _distance_one(self, q, name: str):
        """(array or None, fault code) for one arm's joint vector."""
        if q is None:
            return None, _FAULT_CODE[f"missing_{name}"]
        nj = (self._kern.n_left if name == "left" else self._kern.n_right,)
        if q.__class__ is np.ndarray and q.dtype is _F64 and q.shape == nj:
            return q, 0  # the common case, no copy (the kernel reads any strides)
        try:
            arr = np.asarray(q)
            if arr.dtype.kind not in "biuf":  # complex, strings, objects: cannot be judged
                return None, _FAULT_CODE[f"shape_{name}"]
            arr = arr.astype(np.float64)
        except (TypeError, ValueError):
            return None, _FAULT_CODE[f"shape_{name}"]
        if arr.shape != nj:
            return None, _FAULT_CODE[f"shape_{name}"]
        return arr, 0

    def step(self, t: float, q_left, q_right, *, fault: str = "", qdot_left=None,
             qdot_right=None, saturated: bool = False) -> TickResult:
        """Judge one tick.

        Parameters
        ----------
        t : float, s
            Time of the tick; must increase from tick to tick (else a "time" fault).
        q_left, q_right : array_like, shape (7,), rad, or None
            Joint angles; None means that arm's data is missing.
        fault : str
            A fault found upstream (e.g. "stale_left" from a watchdog); forces the fault
            state with that reason.
        qdot_left, qdot_right : array_like, shape (7,), rad/s, optional
            Joint velocities; the closing speed of the closest pair is computed from them
            (:func:`closing_speed`). Without them (or if not finite) the policies use the
            rate of fall of dc between ticks.
        saturated : bool
            A joint torque of either arm is at its limit (protective stop trigger of the
            "stop" and "combined" policies while dc keeps falling).
        """
        try:
            return self._step(t, q_left, q_right, fault, qdot_left, qdot_right, saturated)
        except Exception:  # a monitor never crashes on input: anything unforeseen is a fault
            try:
                tf = float(t)
            except (TypeError, ValueError):
                tf = math.nan
            return self._emit(tf, math.nan, math.nan, (-1, -1), _FAULT_CODE["internal"])

    def _step(self, t, q_left, q_right, fault: str, qdot_left, qdot_right,
              saturated) -> TickResult:
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        ql, fl = self._distance_one(q_left, "left")
        qr, fr = self._distance_one(q_right, "right")
        code = _FAULT_CODE.get(fault, 0) if fault else 0
        if fault and code == 0:
            raise ValueError(f"unknown fault {fault!r}")
        code = code or fl or fr
        if not math.isfinite(t) or (math.isfinite(self._t_prev) and t <= self._t_prev):
            code = code or _FAULT_CODE["time"]
        d = dc = math.nan
        pair = (-1, -1)
        vq = math.nan
        u = (math.nan, math.nan, math.nan)
        if ql is not None and qr is not None:
            dd, cc, i, j, status, _joint = self._kern.evaluate_one(ql, qr, self._cfg, self._buf)
            if status in (SystemKernel.STATUS_LEFT_NONFINITE,
                          SystemKernel.STATUS_RIGHT_NONFINITE):
                code = code or int(_STATUS_TO_FAULT[status])
            else:
                d, dc, pair = float(dd), float(cc), (int(i), int(j))
                if status:
                    code = code or int(_STATUS_TO_FAULT[status])
                if self._needs_speed and (code == 0 or code in _GEOMETRY_FAULTS):
                    pl = self._buf[2:5].copy()
                    pr = self._buf[5:8].copy()
                    u = tuple(_direction(pl, pr))
                    if qdot_left is not None and qdot_right is not None:
                        try:
                            vql = np.asarray(qdot_left, dtype=np.float64)
                            vqr = np.asarray(qdot_right, dtype=np.float64)
                            if vql.shape == ql.shape and vqr.shape == qr.shape:
                                vq = float(closing_speed(self.system, ql, qr, vql, vqr, pair,
                                                         pl, pr))
                        except (TypeError, ValueError):
                            vq = math.nan
        return self._emit(t, d, dc, pair, code, vq, u, bool(saturated))

    def _emit(self, t, d, dc, pair, code, vq=math.nan, u=(math.nan,) * 3,
              saturated=False) -> TickResult:
        dt = 0.0
        if math.isfinite(t) and math.isfinite(self._t_prev) and t > self._t_prev:
            dt = t - self._t_prev
        if math.isfinite(t) and (not math.isfinite(self._t_prev) or t > self._t_prev):
            self._t_prev = t
        dt1, dc1, code1, vq1, sat1, u1, state1, k1, f1, df1 = self._tick_arrays
        dt1[0] = dt
        dc1[0] = dc if code == 0 or code in _GEOMETRY_FAULTS else math.nan
        code1[0] = code
        vq1[0] = vq
        sat1[0] = 1 if saturated else 0
        u1[0] = u
        _policy_kernel(self._pv, dt1, dc1, code1, vq1, sat1, u1, self._carry, state1, k1, f1,
                       df1)
        kk = float(k1[0])
        fx, fy, fz = float(f1[0, 0]), float(f1[0, 1]), float(f1[0, 2])
        return TickResult(t, d, dc, pair, STATES[state1[0]], kk, kk, FAULTS[code],
                          float(df1[0]), (fx, fy, fz), (-fx, -fy, -fz))

    # -- a whole recording ---------------------------------------------------------------
    def run(self, t, q_left, q_right, *, qdot_left=None, qdot_right=None,
            saturated=None) -> MonitorTrace:
        """Judge a recording, tick by tick, as ``step`` would (continuing its state).

        Parameters
        ----------
        t : array_like, shape (n,), s
        q_left, q_right : array_like, shape (n, 7), rad
            Rows with NaN/inf or out-of-limit angles become faults; they do not raise.
        qdot_left, qdot_right : array_like, shape (n, 7), rad/s, optional
            Joint velocities (as in ``step``).
        saturated : array_like of bool, shape (n,), optional

        Returns
        -------
        MonitorTrace
        """
        t = np.ascontiguousarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"Expected `t` to have shape (n,), got {t.shape}")
        n = t.shape[0]
        ql = np.asarray(q_left, dtype=np.float64)
        qr = np.asarray(q_right, dtype=np.float64)
        for q, nm, nj in ((ql, "q_left", self._kern.n_left),
                          (qr, "q_right", self._kern.n_right)):
            if q.shape != (n, nj):
                raise ValueError(f"Expected `{nm}` to have shape ({n}, {nj}), got {q.shape}")
        if (qdot_left is None) != (qdot_right is None):
            raise ValueError("give both `qdot_left` and `qdot_right` or neither")
        _, outf, outi = self._kern.evaluate(ql, qr, check_limits=self.check_limits)
        status = outi[:, 2]
        # time must be finite and strictly increase from the last good time (as in step);
        # a time fault takes precedence over the kernel's status, as in step
        bad_t = np.empty(n, dtype=np.bool_)
        dt = np.empty(n)
        self._t_prev = float(_time_check(t, self._t_prev, bad_t, dt))
        fault = np.where(bad_t, _FAULT_CODE["time"], _STATUS_TO_FAULT[status])
        geo = (fault == 0) | np.isin(fault, _GEOMETRY_FAULTS)  # dc and witness points known
        dc = np.where(geo, outf[:, 1], np.nan)
        nonfinite = ((status == SystemKernel.STATUS_LEFT_NONFINITE)
                     | (status == SystemKernel.STATUS_RIGHT_NONFINITE))
        d = np.where(nonfinite, np.nan, outf[:, 0])
        dcv = np.where(nonfinite, np.nan, outf[:, 1])
        pair = np.where(nonfinite[:, None], -1, outi[:, :2])
        wl = np.where(nonfinite[:, None], np.nan, outf[:, 2:5])
        wr = np.where(nonfinite[:, None], np.nan, outf[:, 5:8])
        vq = u = None
        if self._needs_speed:
            u = np.where(geo[:, None], _direction(wl, wr), np.nan)
            if qdot_left is not None:
                vl = np.asarray(qdot_left, dtype=np.float64)
                vr = np.asarray(qdot_right, dtype=np.float64)
                for v, nm, nj in ((vl, "qdot_left", self._kern.n_left),
                                  (vr, "qdot_right", self._kern.n_right)):
                    if v.shape != (n, nj):
                        raise ValueError(f"Expected `{nm}` to have shape ({n}, {nj}), got "
                                         f"{v.shape}")
                vq = closing_speed(self.system, ql, qr, vl, vr, pair, wl, wr)
        sat = None
        if saturated is not None:
            sat = np.asarray(saturated).astype(np.int64)
            if sat.shape != (n,):
                raise ValueError(f"Expected `saturated` to have shape ({n},), got {sat.shape}")
        state, k, f, df = _policy_run(self._pv, dt, dc, fault, self._carry, vq, sat, u)
        return MonitorTrace(t=t, distance=d, clearance=dcv, pair=pair, state=state,
                            stiffness_left=k, stiffness_right=k.copy(), fault=fault,
                            left_point=wl, right_point=wr, threshold=df, force_left=f,
                            force_right=-f)
