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
(``policy_kernel`` in :mod:`dualarm.monitor._kernels`) reads the parameters by name from
one record of :data:`PARAMS_DTYPE` and carries its state between calls in one record of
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

from dualarm import _aot
from dualarm.monitor._layout import CARRY_DTYPE, PARAMS_DTYPE
from dualarm.monitor._layout import FEATURE_NAMES as _FEATURE_NAMES
from dualarm.monitor._layout import FLOAT_FIELDS as _FLOAT_FIELDS
from dualarm.names import POLICIES

__all__ = ["CARRY_DTYPE", "DEFAULT_FAULT_HOLD", "FEATURES", "MAX_FAULT_HOLD", "PARAMS_DTYPE",
           "PolicyOutput",
           "StiffnessPolicy", "new_carry", "new_step_work", "policy_step",
           "record_bytes", "run_policy", "settings_from_record", "settings_record",
           "time_check", "unchecked_policy_step"]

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

    def to_dict(self) -> dict:
        """The ``[monitor]`` table of this policy: ``policy`` (its kind) and every parameter
        (SI units, as the attributes); :meth:`from_dict` reads it back to an equal policy."""
        return {"policy": self.kind, **{f: float(getattr(self, f)) for f in _FLOAT_FIELDS}}

    def with_kind(self, kind: str) -> StiffnessPolicy:
        """This policy's parameters under another ``kind`` (a name in POLICIES): what a
        policy name given alone does to the policy it replaces (``--policy`` over a
        ``[monitor]`` table, or over the policy a log records). ValueError as the
        constructor's."""
        d = self.to_dict()
        d["policy"] = kind
        return StiffnessPolicy.from_dict(d)

    @property
    def features(self) -> frozenset[str]:
        """The features of this policy (:data:`FEATURES`)."""
        return FEATURES[self.kind]

    def threshold(self, df: float, closing_speed: float) -> float:
        """The speed-aware threshold, m (ISO/TS 15066 speed-and-separation form).

        ``df + reaction_time * v + v**2 / (2 * brake_decel) + margin`` with
        v = max(closing_speed, 0) m/s; for policies without it: df. A closing speed that is
        not finite is a ValueError: an unknown speed has no threshold (the monitor then
        uses the rate of fall of dc between ticks); so is a df that is not a finite number
        > 0 m (``dc < NaN`` never detects).
        """
        d = float(df)
        if not (math.isfinite(d) and d > 0.0):
            raise ValueError(f"Expected `df` a finite threshold > 0 m, got {df!r}")
        if "speed_aware" not in self.features:
            return d
        if not math.isfinite(float(closing_speed)):
            raise ValueError(f"Expected a finite `closing_speed` (m/s), got {closing_speed!r}")
        v = max(float(closing_speed), 0.0)
        return float(d + self.reaction_time * v + v * v / (2.0 * self.brake_decel)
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


#: The largest fault hold, s: of the monitor, ``--fault-hold``, ``[service] fault_hold`` and
#: a log's record alike (a larger value is a unit mistake: 250 for 250 ms; one bound, so a
#: monitor never runs with a hold its own log could not be replayed with).
MAX_FAULT_HOLD = 10.0


def settings_record(policy: StiffnessPolicy | str, fault_hold: float) -> dict:
    """What a log records of the monitor that judged its rows: :meth:`StiffnessPolicy.to_dict`
    (``policy``: a StiffnessPolicy or a name of POLICIES) and ``fault_hold`` (s);
    :func:`settings_from_record` reads it back."""
    if isinstance(policy, str):
        policy = StiffnessPolicy(kind=policy)
    if not isinstance(policy, StiffnessPolicy):
        raise ValueError(f"Expected `policy` to be a StiffnessPolicy or a name of {POLICIES}, "
                         f"got {type(policy).__name__}")
    return {**policy.to_dict(), "fault_hold": _check_fault_hold(fault_hold)}


def settings_from_record(record: dict) -> tuple[StiffnessPolicy, float]:
    """(the policy, the fault hold in s) of a :func:`settings_record`; ValueError (one line)
    for a record that is not exactly one: a key missing (a value that is not recorded is
    not known, and is never filled in with a default), an unknown key, a policy that does
    not exist, a value out of range, a fault hold above MAX_FAULT_HOLD s."""
    if not isinstance(record, dict):
        raise ValueError(f"Expected the monitor settings to be a table, got "
                         f"{type(record).__name__}")
    want = {"policy", *_FLOAT_FIELDS, "fault_hold"}
    missing = sorted(want - set(record))
    if missing:
        raise ValueError(f"the monitor settings lack {', '.join(missing)} (a recorded value "
                         "is never filled in with a default)")
    extra = sorted(set(record) - want)
    if extra:
        raise ValueError(f"unknown key(s) {extra} in the monitor settings; expected "
                         f"{sorted(want)}")
    d = dict(record)
    hold = d.pop("fault_hold")
    if isinstance(hold, (int, float)) and not isinstance(hold, bool) and hold > MAX_FAULT_HOLD:
        raise ValueError(f"the recorded fault_hold {hold:g} s is above the largest "
                         f"{MAX_FAULT_HOLD:g} s")
    hold = _check_fault_hold(hold)
    if not isinstance(d["policy"], str):
        raise ValueError(f"Expected `policy` to be a name of {POLICIES}, got {d['policy']!r}")
    try:
        return StiffnessPolicy.from_dict(d), hold
    except (TypeError, ValueError) as exc:
        raise ValueError(str(exc).replace("policy `kind`", "`policy`")) from None


def _check_fault_hold(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
            not 0 <= v <= MAX_FAULT_HOLD:
        raise ValueError(f"Expected `fault_hold` to be a number in [0, {MAX_FAULT_HOLD:g}] s "
                         f"(seconds: milliseconds given?), got {v!r}")
    return float(v)


def new_carry() -> np.ndarray:
    """The loop's state before the first tick: a (1,) array of :data:`CARRY_DTYPE`."""
    c = np.zeros(1, dtype=CARRY_DTYPE)
    c["stiffness"] = np.nan  # no previous stiffness
    c["dc_prev"] = np.nan    # no previous dc
    c["t_stop"] = np.nan     # not stopped
    c["t_hold"] = np.nan     # no fault hold
    return c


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


_COMPILED = _aot.policy_kernels()
#: :func:`policy_step` without its checks: the monitor's per-tick call, for arrays made by
#: :func:`record_bytes` and :func:`new_step_work` only. The ahead-of-time build when it
#: matches the installed sources (it reads its arrays unchecked: anything else may crash
#: the process), else numba's JIT (``dualarm.kernel_info()["policy"]``); the same bits.
unchecked_policy_step = _COMPILED.policy_step


def _bytes_of(x, dtype: np.dtype, name: str) -> None:
    if not (isinstance(x, np.ndarray) and x.dtype == np.uint8 and x.ndim == 1
            and x.flags.c_contiguous and x.shape[0] == dtype.itemsize):
        raise ValueError(f"Expected `{name}` to be record_bytes() of a {name[:-6]} record "
                         f"({dtype.itemsize} contiguous uint8)")


def _vector_of(x, dtype, n: int, name: str) -> None:
    if not (isinstance(x, np.ndarray) and x.dtype == dtype and x.ndim == 1
            and x.flags.c_contiguous and x.shape[0] >= n):
        raise ValueError(f"Expected `{name}` to be a contiguous {np.dtype(dtype).name} array "
                         f"of at least {n} values (new_step_work() / the recording's length)")


def policy_step(p_bytes, carry_bytes, work_f, work_i, dt, dc, fault, vq, saturated, ux, uy,
                uz) -> tuple:
    """One tick of the compiled policy loop, without allocating arrays.

    p_bytes: the params record as bytes (:func:`record_bytes` of
    :meth:`StiffnessPolicy.params`); carry_bytes: the carry's bytes (:func:`record_bytes`
    of :func:`new_carry`, a view: the carry is updated in place); work_f, work_i:
    :func:`new_step_work`; dt s, dc m, fault (int code), vq m/s (closing speed, NaN:
    unknown), saturated (int, 1: a torque limit saturated), ux, uy, uz (unit witness
    direction, NaN: unknown).

    Returns (state code, stiffness N/m, force x, y, z N on the left arm, threshold m,
    reported fault code, held). Raises ValueError for arrays the compiled loop cannot read
    (:data:`unchecked_policy_step` is the same call without these checks).
    """
    _bytes_of(p_bytes, PARAMS_DTYPE, "p_bytes")
    _bytes_of(carry_bytes, CARRY_DTYPE, "carry_bytes")
    _vector_of(work_f, np.float64, 11, "work_f")
    _vector_of(work_i, np.int64, 4, "work_i")
    return unchecked_policy_step(p_bytes, carry_bytes, work_f, work_i, float(dt), float(dc),
                                 int(fault), float(vq), int(saturated), float(ux), float(uy),
                                 float(uz))


def time_check(t: np.ndarray, last: float, bad: np.ndarray, dt: np.ndarray) -> float:
    """The time faults and steps of a recording, continuing from the last good time.

    t (n,) float64 s, contiguous; last: the last good time before it, s (NaN: none).
    Writes bad (n,) bool (t[i] not finite or not after the last good time) and dt (n,)
    float64 s (t[i] - the last good time, 0 for a bad time or the first tick); returns the
    new last good time. Raises ValueError for arrays the compiled loop cannot read.
    """
    if not (isinstance(t, np.ndarray) and t.ndim == 1):
        raise ValueError("Expected `t` to be a 1-d array")
    n = t.shape[0]
    _vector_of(t, np.float64, n, "t")
    _vector_of(bad, np.bool_, n, "bad")
    _vector_of(dt, np.float64, n, "dt")
    return float(_COMPILED.time_check(t, float(last), bad, dt))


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
    """The compiled policy loop on arrays (NumPy in, NumPy out; the arrays are checked and
    made contiguous here, then the loop runs as :func:`policy_step` does).

    ``params``: :meth:`StiffnessPolicy.params`; dt, dc (n,) s, m; fault (n,) int codes;
    ``carry`` (:func:`new_carry`) is updated in place when given; vq (n,) m/s, sat (n,)
    int and u (n, 3) are optional (unknown, not saturated, unknown).
    """
    dc = np.ascontiguousarray(dc, dtype=np.float64)
    n = dc.shape[0]
    dt = np.ascontiguousarray(dt, dtype=np.float64)
    fault = np.ascontiguousarray(fault, dtype=np.int64)
    carry = new_carry() if carry is None else carry
    vq = np.full(n, np.nan) if vq is None else np.ascontiguousarray(vq, dtype=np.float64)
    sat = np.zeros(n, np.int64) if sat is None else np.ascontiguousarray(sat, dtype=np.int64)
    u = np.full((n, 3), np.nan) if u is None else np.ascontiguousarray(u, dtype=np.float64)
    if not (dc.shape == dt.shape == fault.shape == vq.shape == sat.shape == (n,)
            and u.shape == (n, 3)):
        raise ValueError(f"Expected dt, dc, fault, vq, sat of shape ({n},) and u of shape "
                         f"({n}, 3), got {dt.shape}, {dc.shape}, {fault.shape}, {vq.shape}, "
                         f"{sat.shape}, {u.shape}")
    if getattr(params, "dtype", None) != PARAMS_DTYPE or np.ndim(params) != 0:
        raise ValueError("Expected `params` to be a record of StiffnessPolicy.params()")
    if not (isinstance(carry, np.ndarray) and carry.dtype == CARRY_DTYPE
            and carry.shape == (1,) and carry.flags.c_contiguous):
        raise ValueError("Expected `carry` to be new_carry()'s (1,) array")
    out = PolicyOutput(np.empty(n, dtype=np.int64), np.empty(n), np.empty((n, 3)),
                       np.empty(n), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.bool_))
    _COMPILED.policy_run(
        record_bytes(params), record_bytes(carry), dt, dc, fault, vq, sat, u, out.state,
        out.stiffness, out.force, out.threshold, out.fault, out.held)
    return out
