"""CollisionMonitor: dc against df every tick, a state, and the commanded response.

States (``STATES``): ``"safe"`` (dc >= df, or released by the policy), ``"detected"``
(dc < df: stiffen), ``"fault"`` (the input could not be judged: NaN, out-of-limit joints,
a missing arm, a wrong shape or type, time not increasing, a fault reported upstream; or
the fault hold after a fault, see below), ``"stop"`` (a protective stop: the robots must
hold). A fault always commands the stiff value and is never reported as safe. The
repulsion force on a fault depends on whether the geometry is known:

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

**Fault hold** (``fault_hold`` s, default 0): after a fault clears, the ticks keep the
state ``"fault"``, the stiff value and the held fault's reason, with ``held = True``, until
``fault_hold`` s have passed since the first tick without the fault; see
:mod:`dualarm.monitor.policy`. The commands hold :data:`DEFAULT_FAULT_HOLD` s.

The policies (``POLICIES``) and their parameters are :class:`StiffnessPolicy`
(:mod:`dualarm.monitor.policy`).

The monitor computes commands; it does not move the robots. It runs beside, never instead
of, each robot's certified safety functions (on the LBR iiwa: the Sunrise safety
configuration, e.g. Cartesian velocity and workspace monitoring and collision detection
from the joint torques).

The policy logic is one compiled loop (:func:`dualarm.monitor.policy.policy_step` and
:func:`dualarm.monitor.policy.run_policy` run it) used both tick by tick
(:meth:`CollisionMonitor.step`) and over whole recordings
(:meth:`CollisionMonitor.run`), so a replayed log and a live run give identical results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dualarm.distance.system import DualArmSystem, SystemKernel
from dualarm.model.plausible import unprotective, waived
from dualarm.monitor.policy import (
    DEFAULT_FAULT_HOLD,
    PolicyOutput,
    StiffnessPolicy,
    new_carry,
    new_step_work,
    record_bytes,
    run_policy,
    time_check,
    unchecked_policy_step,
)
from dualarm.names import FAULTS, POLICIES, STATES

__all__ = [
    "DEFAULT_FAULT_HOLD",
    "FAULTS",
    "POLICIES",
    "STATES",
    "UPSTREAM_FAULTS",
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
_GEOMETRY_FAULTS = (_FAULT_CODE["limit_left"], _FAULT_CODE["limit_right"])
#: kernel statuses of a non-finite input (d, dc and the witness points unknown)
_NONFINITE = (SystemKernel.STATUS_LEFT_NONFINITE, SystemKernel.STATUS_RIGHT_NONFINITE)
#: upstream faults a recording may carry (a watchdog's verdict: not recomputed from angles)
UPSTREAM_FAULTS: tuple[str, ...] = ("missing_left", "missing_right", "stale_left",
                                    "stale_right")


def _policy_run(pv, dt, dc, fault, carry=None, vq=None, sat=None, u=None):
    """The policy kernel on arrays: (state (n,) int, stiffness (n,) N/m, force_left (n, 3)
    N, threshold (n,) m); ``pv`` from :meth:`StiffnessPolicy.params`, ``carry`` (from
    :func:`dualarm.monitor.policy.new_carry`) updated in place when given."""
    out = run_policy(pv, dt, dc, fault, carry, vq, sat, u)
    return out.state, out.stiffness, out.force, out.threshold


def closing_speed(system: DualArmSystem, q_left, q_right, qdot_left, qdot_right, pair,
                  left_point, right_point, *, h: float = 1e-6) -> np.ndarray:
    """Closing speed of the closest pair from the joint velocities, m/s (> 0: approaching).

    Key-segment model: each witness point is held at its parameter along its key segment,
    and its velocity is the directional derivative of the key points along qdot (central
    difference with step ``h`` s: ``(K(q + h qdot) - K(q - h qdot)) / 2h`` = J(q) qdot to
    O(h^2)), through :meth:`DualArmSystem.key_points`. Per-link model: each witness point is
    held fixed in its link's frame, and its velocity is the same central difference of that
    frame (:meth:`Arm.frames`). The closing speed is ``-u . (v_left - v_right)`` with ``u``
    the unit witness direction left point - right point (the rate of fall of d).

    Parameters
    ----------
    q_left, q_right, qdot_left, qdot_right : array_like, shape (..., 7), rad and rad/s
    pair : array_like of int, shape (..., 2)
        Closest (left, right) element of the system's model: key segments, or links of the
        per-link model (``DistanceResult.elements``, ``TickResult.elements``).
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
    if getattr(system, "model", "key-segments") == "per-link":
        return _closing_speed_links(system, ql, qr, vl, vr, pair, pl, pr, h)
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


def _link_point_velocity(arm, base, frames, q, v, e, p, h):
    """Velocity (..., 3) of the points p (..., 3) held fixed in chain frame ``frames[e]``
    of ``arm`` (mounted by ``base``) at q moving with qdot = v; NaN where e < 0."""
    qq = np.stack([q, q + h * v, q - h * v], axis=-2)  # (..., 3, n)
    F = arm.frames(qq, check_limits=False)  # (..., 3, n + 2, 4, 4)
    f = np.asarray(frames)[np.clip(e, 0, len(frames) - 1)]
    W = base @ np.take_along_axis(F, f[..., None, None, None, None], axis=-3)[..., 0, :, :]
    R0, t0 = W[..., 0, :3, :3], W[..., 0, :3, 3]
    local = np.einsum("...ji,...j->...i", R0, p - t0)  # R0^T (p - t0)
    moved = np.einsum("...kij,...j->...ki", W[..., 1:, :3, :3], local) + W[..., 1:, :3, 3]
    vel = (moved[..., 0, :] - moved[..., 1, :]) / (2.0 * h)
    return np.where((e < 0)[..., None], np.nan, vel)


def _closing_speed_links(system, ql, qr, vl, vr, pair, pl, pr, h):
    """closing_speed of a per-link system (witness points fixed in their links' frames)."""
    pair = np.asarray(pair, dtype=np.int64)
    shape = pl.shape[:-1]
    with np.errstate(invalid="ignore"):
        ok = (np.isfinite(ql).all(axis=-1) & np.isfinite(qr).all(axis=-1)
              & np.isfinite(vl).all(axis=-1) & np.isfinite(vr).all(axis=-1))
        z = ~ok[..., None]
        args = [np.where(z, 0.0, x) for x in (ql, vl, qr, vr)]
        fl = [c.frame for c in system.links[0]]
        fr = [c.frame for c in system.links[1]]
        v_l = _link_point_velocity(system.left, np.asarray(system.base_left), fl, args[0],
                                   args[1], pair[..., 0], pl, h)
        v_r = _link_point_velocity(system.right, np.asarray(system.base_right), fr, args[2],
                                   args[3], pair[..., 1], pr, h)
        w = pl - pr
        dist = np.sqrt(np.einsum("...i,...i", w, w))
        u = w / np.where(dist > 0, dist, 1.0)[..., None]
        vc = -np.einsum("...i,...i", u, v_l - v_r)
        unknown = ~ok | ~(dist > 0) | ~np.isfinite(vc)
    out = np.where(unknown, np.nan, vc).reshape(shape)
    return np.float64(out) if out.ndim == 0 else out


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
_NAN3 = (math.nan, math.nan, math.nan)
_UNKNOWN_PAIR = (-1, -1)
_TIME = _FAULT_CODE["time"]
_isfinite = math.isfinite
_NDARRAY = np.ndarray
_new_tuple = tuple.__new__   # a named tuple from its fields, without the keyword parsing


class TickResult(NamedTuple):
    """What the monitor says for one tick (an immutable named tuple).

    Attributes
    ----------
    t : float, s
    distance, clearance : float, m
        d and dc (NaN when they could not be computed).
    pair : tuple[int, int]
        Closest (left, right) key segment, (-1, -1) when unknown.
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
    held : bool
        The tick is in the fault hold: its own input was judged, but a fault cleared less
        than ``fault_hold`` s ago (state "fault", ``fault`` the held fault's reason).
    elements : tuple[int, int]
        The closest pair in the distance model's own terms (``system.element_names``):
        the key segments again, or the (left, right) links of the per-link model;
        (-1, -1) when unknown.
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
    held: bool = False
    elements: tuple[int, int] = (-1, -1)

    @property
    def safe(self) -> bool:
        """True only if the state is "safe" (never for a fault)."""
        return self.state == "safe"


def _empty_f(n: int = 0) -> np.ndarray:
    return np.zeros((n, 3))


@dataclass(frozen=True)
class MonitorTrace:
    """The monitor over a recording, one row per tick (see TickResult for each field).

    Attributes
    ----------
    t : ndarray, shape (n,), s
    distance, clearance : ndarray, shape (n,), m
        d and dc; NaN where they could not be computed.
    pair : ndarray, shape (n, 2), int
        The closest key segments (left, right), (-1, -1) where unknown.
    state, fault : ndarray, shape (n,), int
        Codes into :data:`STATES` and :data:`FAULTS` (``state_names``, ``fault_names``).
    stiffness_left, stiffness_right : ndarray, shape (n,), N/m
    left_point, right_point : ndarray, shape (n, 3), m, O_base
        The witness points of the closest pair.
    threshold : ndarray, shape (n,), m
        The df in effect.
    force_left, force_right : ndarray, shape (n, 3), N, O_base
        The repulsion forces (zeros for a policy without one).
    held : ndarray, shape (n,), bool
        The row is in the fault hold.
    elements : ndarray, shape (n, 2), int, or None
        The closest pair in the model's own terms (links of a per-link system).
    """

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
    #: (n,) bool: the row is in the fault hold (state fault, the held fault's reason)
    held: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.bool_), repr=False)
    #: (n, 2) int: the closest pair in the model's own terms (see TickResult.elements)
    elements: np.ndarray | None = field(default=None, repr=False)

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
    fault_hold : float, s
        After a fault clears, keep the fault state and the stiff command this long (from
        the first tick without the fault; default 0: none). See
        :mod:`dualarm.monitor.policy`; the commands use :data:`DEFAULT_FAULT_HOLD`.

    Notes
    -----
    ``step`` never raises on bad joint data: it returns the fault state with the stiff
    value and the reason. Only a wrong ``system``/``policy``/``fault_hold`` at construction
    raises, and a system that cannot protect (df below 0.02 m, a key-segment radius below
    0.02 m: :func:`dualarm.model.plausible.unprotective`) unless the system's
    ``allow_out_of_range`` names it.
    """

    def __init__(self, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
                 check_limits: bool = True, fault_hold: float = 0.0) -> None:
        if not isinstance(system, DualArmSystem):
            raise ValueError(f"Expected `system` to be a DualArmSystem, got "
                             f"{type(system).__name__}")
        if isinstance(policy, str):
            policy = StiffnessPolicy(kind=policy)
        if not isinstance(policy, StiffnessPolicy):
            raise ValueError(f"Expected `policy` to be a name in {POLICIES} or a "
                             f"StiffnessPolicy, got {policy!r}")
        bad = {n: why for n, why in unprotective(system).items()
               if not waived(n, system.allow_out_of_range)}
        if bad:   # every one at once, in one line
            raise ValueError("; ".join(bad.values()) + "; build the system with "
                             f"allow_out_of_range={sorted(bad)!r} to monitor it anyway")
        self.system = system
        self.policy = policy
        self.check_limits = bool(check_limits)
        self._pv = policy.params(system.threshold, fault_hold=fault_hold)
        self.fault_hold = float(self._pv["fault_hold"])
        self._kern = system.kernel
        self._seg_l, self._seg_r = (tuple(int(v) for v in a) for a in system.element_segments)
        self._cfg = self._kern.single_config(check_limits=self.check_limits)
        self._evaluate_one = self._kern.evaluate_one  # the compiled call, chosen once a process
        self._shape_l, self._shape_r = (self._kern.n_left,), (self._kern.n_right,)
        self._buf = self._kern.new_buffer()  # scratch of the compiled tick (a monitor is stateful)
        # the policy's tick: its parameters' bytes and its scratch
        self._pv_bytes = record_bytes(self._pv)
        self._work_f, self._work_i = new_step_work()
        self._needs_speed = bool(policy.features & {"speed_aware", "repulsion", "stop"})
        self.reset()

    def reset(self) -> None:
        """Forget the previous tick (hysteresis memory, ramp, force, stop, fault hold, last
        time)."""
        self._carry = new_carry()
        self._carry_bytes = record_bytes(self._carry)  # a view: policy_step updates the carry
        self._t_prev = math.nan

    # -- one tick ------------------------------------------------------------------------
    def _distance_one(self, q, name: str):
        """(array or None, fault code) for one arm's joint vector."""
        if q is None:
            return None, _FAULT_CODE[f"missing_{name}"]
        nj = self._shape_l if name == "left" else self._shape_r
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
            Joint velocities, both or neither; the closing speed of the closest pair is
            computed from them (:func:`closing_speed`). Without them (or if not finite)
            the policies use the rate of fall of dc between ticks. One given without the
            other, or of another shape, is a ``shape_left``/``shape_right`` fault.
        saturated : bool
            A joint torque of either arm is at its limit (protective stop trigger of the
            "stop" and "combined" policies while dc keeps falling).

        Returns
        -------
        TickResult
            dc, the state, the commands of this tick and the fault if any (the attributes
            and their units: :class:`TickResult`). Never raises: an input it cannot judge
            is a fault.
        """
        try:
            return self._step(t, q_left, q_right, fault, qdot_left, qdot_right, saturated)
        except Exception:  # a monitor never crashes on input: anything unforeseen is a fault
            try:
                tf = float(t)
            except (TypeError, ValueError):
                tf = math.nan
            return self._emit(tf, math.nan, math.nan, (-1, -1), _FAULT_CODE["internal"])

    def step_arrays(self, t: float, q_left: np.ndarray, q_right: np.ndarray,
                    fault: str = "") -> TickResult:
        """:meth:`step` for a caller that holds its angles in float64 arrays: the fast path
        of the monitor service's tick (its own buffers, filled from decoded datagrams).

        ``t`` a float (s), ``q_left`` and ``q_right`` float64 arrays of shape (n_left,)
        and (n_right,) (any strides), ``fault`` as in :meth:`step`; no joint velocities,
        not saturated. Arguments of any other type, dtype or shape (None included) are
        judged by :meth:`step` itself; so the result is always the one :meth:`step` gives
        for the same arguments, and it never raises (an unforeseen error is an
        ``"internal"`` fault).
        """
        if not (t.__class__ is float and q_left.__class__ is _NDARRAY
                and q_right.__class__ is _NDARRAY and q_left.dtype is _F64
                and q_right.dtype is _F64 and q_left.shape == self._shape_l
                and q_right.shape == self._shape_r):
            return self.step(t, q_left, q_right, fault=fault)
        try:
            code = _FAULT_CODE[fault] if fault else 0   # unknown: KeyError, an internal fault
            tp = self._t_prev
            if not _isfinite(t) or (_isfinite(tp) and t <= tp):
                code = code or _TIME
            d = dc = math.nan
            pair = elements = _UNKNOWN_PAIR
            u = _NAN3
            dd, cc, i, j, status, _joint = self._evaluate_one(q_left, q_right, self._cfg,
                                                              self._buf)
            if status in _NONFINITE:
                code = code or int(_STATUS_TO_FAULT[status])
            else:
                d, dc = float(dd), float(cc)
                elements = (int(i), int(j))
                pair = (self._seg_l[elements[0]], self._seg_r[elements[1]])
                if status:
                    code = code or int(_STATUS_TO_FAULT[status])
                if self._needs_speed and (code == 0 or code in _GEOMETRY_FAULTS):
                    u = tuple(_direction(self._buf[2:5].copy(), self._buf[5:8].copy()))
            # _emit, inline
            dt = 0.0
            if _isfinite(t):
                if not _isfinite(tp):
                    self._t_prev = t
                elif t > tp:
                    dt = t - tp
                    self._t_prev = t
            ux, uy, uz = u
            state, kk, fx, fy, fz, df, fo, held = unchecked_policy_step(
                self._pv_bytes, self._carry_bytes, self._work_f, self._work_i, dt,
                dc if code == 0 or code in _GEOMETRY_FAULTS else math.nan, code, math.nan, 0,
                ux, uy, uz)
            return _new_tuple(TickResult, (t, d, dc, pair, STATES[state], kk, kk, FAULTS[fo],
                                           df, (fx, fy, fz), (-fx, -fy, -fz), held, elements))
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
        if qdot_left is not None or qdot_right is not None:
            # velocities given but not one per joint of each arm: a caller's mistake whose
            # closing speed is unknown, so a fault (stiff), never a silent fallback
            for v, side, n in ((qdot_left, "left", self._kern.n_left),
                               (qdot_right, "right", self._kern.n_right)):
                if v is None or np.shape(v) != (n,):
                    code = code or _FAULT_CODE[f"shape_{side}"]
        if not math.isfinite(t) or (math.isfinite(self._t_prev) and t <= self._t_prev):
            code = code or _FAULT_CODE["time"]
        d = dc = math.nan
        pair = elements = (-1, -1)
        vq = math.nan
        u = (math.nan, math.nan, math.nan)
        if ql is not None and qr is not None:
            dd, cc, i, j, status, _joint = self._evaluate_one(ql, qr, self._cfg, self._buf)
            if status in _NONFINITE:
                code = code or int(_STATUS_TO_FAULT[status])
            else:
                d, dc = float(dd), float(cc)
                elements = (int(i), int(j))
                pair = (self._seg_l[elements[0]], self._seg_r[elements[1]])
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
                                vq = float(closing_speed(self.system, ql, qr, vql, vqr,
                                                         elements, pl, pr))
                        except (TypeError, ValueError):
                            vq = math.nan
        return self._emit(t, d, dc, pair, code, vq, u, bool(saturated), elements)

    def _emit(self, t, d, dc, pair, code, vq=math.nan, u=(math.nan,) * 3,
              saturated=False, elements=(-1, -1)) -> TickResult:
        dt = 0.0
        if math.isfinite(t) and math.isfinite(self._t_prev) and t > self._t_prev:
            dt = t - self._t_prev
        if math.isfinite(t) and (not math.isfinite(self._t_prev) or t > self._t_prev):
            self._t_prev = t
        ux, uy, uz = u
        state, kk, fx, fy, fz, df, fo, held = unchecked_policy_step(
            self._pv_bytes, self._carry_bytes, self._work_f, self._work_i, dt,
            dc if code == 0 or code in _GEOMETRY_FAULTS else math.nan, code, vq,
            1 if saturated else 0, ux, uy, uz)
        return _new_tuple(TickResult, (t, d, dc, pair, STATES[state], kk, kk, FAULTS[fo], df,
                                       (fx, fy, fz), (-fx, -fy, -fz), held, elements))

    # -- a whole recording ---------------------------------------------------------------
    def run(self, t, q_left, q_right, *, qdot_left=None, qdot_right=None,
            saturated=None, fault=None, key_points: np.ndarray | None = None
            ) -> MonitorTrace:
        """Judge a recording, tick by tick, as ``step`` would (continuing its state).

        Parameters
        ----------
        t : array_like, shape (n,), s
        q_left, q_right : array_like, shape (n, 7), rad
            Rows with NaN/inf or out-of-limit angles become faults; they do not raise.
        qdot_left, qdot_right : array_like, shape (n, 7), rad/s, optional
            Joint velocities (as in ``step``).
        saturated : array_like of bool, shape (n,), optional
        fault : array_like of str, shape (n,), optional
            Faults found upstream, as ``step``'s ``fault`` ("" for none; e.g. the
            ``stale_left`` of a recorded watchdog).
        key_points : ndarray, shape (n, 2, 5, 3), float64, C-contiguous, optional
            A preallocated output: both arms' key points A..E (m, O_base; ``[:, 0]`` left)
            from the kinematics of the distance (``SystemKernel.evaluate``); NaN for an arm
            whose angles are not finite.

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
        upstream = None
        if fault is not None:
            names = np.asarray(fault, dtype=object)
            if names.shape != (n,):
                raise ValueError(f"Expected `fault` to have shape ({n},), got {names.shape}")
            try:
                upstream = np.fromiter((_FAULT_CODE[str(f)] for f in names), np.int64, n)
            except KeyError as exc:
                raise ValueError(f"Expected `fault` names in {FAULTS}, got {exc.args[0]!r}"
                                 ) from None
        _, outf, outi = self._kern.evaluate(ql, qr, check_limits=self.check_limits,
                                            key_points=key_points)
        status = outi[:, 2]
        # time must be finite and strictly increase from the last good time (as in step);
        # an upstream fault comes first, then a time fault, then the kernel's status
        bad_t = np.empty(n, dtype=np.bool_)
        dt = np.empty(n)
        self._t_prev = time_check(np.ascontiguousarray(t, dtype=np.float64), self._t_prev,
                                  bad_t, dt)
        fault = np.where(bad_t, _FAULT_CODE["time"], _STATUS_TO_FAULT[status])
        if upstream is not None:
            fault = np.where(upstream != 0, upstream, fault)
        geo = (fault == 0) | np.isin(fault, _GEOMETRY_FAULTS)  # dc and witness points known
        dc = np.where(geo, outf[:, 1], np.nan)
        nonfinite = ((status == SystemKernel.STATUS_LEFT_NONFINITE)
                     | (status == SystemKernel.STATUS_RIGHT_NONFINITE))
        d = np.where(nonfinite, np.nan, outf[:, 0])
        dcv = np.where(nonfinite, np.nan, outf[:, 1])
        elements = np.where(nonfinite[:, None], -1, outi[:, :2])
        seg_l, seg_r = self.system.element_segments
        pair = np.where(nonfinite[:, None], -1,
                        np.stack([seg_l[np.maximum(elements[:, 0], 0)],
                                  seg_r[np.maximum(elements[:, 1], 0)]], axis=1))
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
                vq = closing_speed(self.system, ql, qr, vl, vr, elements, wl, wr)
        sat = None
        if saturated is not None:
            sat = np.asarray(saturated).astype(np.int64)
            if sat.shape != (n,):
                raise ValueError(f"Expected `saturated` to have shape ({n},), got {sat.shape}")
        out: PolicyOutput = run_policy(self._pv, dt, dc, fault, self._carry, vq, sat, u)
        f = out.force
        k = out.stiffness
        return MonitorTrace(t=t, distance=d, clearance=dcv, pair=pair, state=out.state,
                            stiffness_left=k, stiffness_right=k.copy(), fault=out.fault,
                            left_point=wl, right_point=wr, threshold=out.threshold,
                            force_left=f, force_right=-f, held=out.held, elements=elements)
