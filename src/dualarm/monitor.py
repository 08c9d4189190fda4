"""CollisionMonitor: dc against df every tick, a state, and the commanded stiffness.

States (``STATES``): ``"safe"`` (dc >= df, or released by the policy), ``"detected"``
(dc < df: stiffen), ``"fault"`` (the input could not be judged: NaN, out-of-limit joints,
a missing arm, a wrong shape or type, time not increasing, a fault reported upstream). A
fault always commands the stiff value and is never reported as safe. When several faults
apply to one tick the reason is the first of: upstream, missing/shape, time, non-finite /
out-of-limit angles (the same in ``step`` and ``run``); an unknown upstream reason or any
unforeseen error is reported as ``"internal"``.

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

from dualarm.system import DualArmSystem, SystemKernel

__all__ = [
    "FAULTS",
    "POLICIES",
    "STATES",
    "CollisionMonitor",
    "MonitorTrace",
    "StiffnessPolicy",
    "TickResult",
]

STATES: tuple[str, ...] = ("safe", "detected", "fault")
POLICIES: tuple[str, ...] = ("paper", "hysteresis", "smooth")
#: Fault codes (index = code); 0 means no fault.
FAULTS: tuple[str, ...] = (
    "", "nonfinite_left", "nonfinite_right", "limit_left", "limit_right", "missing_left",
    "missing_right", "shape_left", "shape_right", "time", "stale_left", "stale_right",
    "internal",
)
_FAULT_CODE = {name: i for i, name in enumerate(FAULTS)}
_F64 = np.dtype(np.float64)
# kernel status (SystemKernel.STATUS_*) -> fault code
_STATUS_TO_FAULT = np.array([0, 1, 2, 3, 4], dtype=np.int64)
_KIND = {name: i for i, name in enumerate(POLICIES)}


@dataclass(frozen=True)
class StiffnessPolicy:
    """How the commanded Cartesian stiffness follows dc.

    Attributes
    ----------
    kind : "paper", "hysteresis" or "smooth"
    k_safe, k_stiff : float, N/m
        Stiffness per axis when far / when detected (paper: 100 and 3000).
    band : float, m
        Hysteresis band above df ("hysteresis").
    width : float, m
        Ramp width above df ("smooth").
    rate : float, N/m/s
        Largest change of the commanded stiffness per second ("smooth").
    """

    kind: str = "paper"
    k_safe: float = 100.0
    k_stiff: float = 3000.0
    band: float = 0.02
    width: float = 0.05
    rate: float = 30000.0

    def __post_init__(self) -> None:
        if self.kind not in POLICIES:
            raise ValueError(f"Expected policy `kind` to be one of {POLICIES}, got {self.kind!r}")
        for name in ("k_safe", "k_stiff", "band", "width", "rate"):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                    or v < 0):
                raise ValueError(f"Expected policy `{name}` to be a finite number >= 0, "
                                 f"got {v!r}")
        if self.k_stiff < self.k_safe:
            raise ValueError(f"Expected `k_stiff` >= `k_safe`, got {self.k_stiff} < "
                             f"{self.k_safe}")
        if self.kind == "smooth" and (self.width <= 0 or self.rate <= 0):
            raise ValueError("the smooth policy needs `width` > 0 and `rate` > 0")

    @classmethod
    def from_dict(cls, d: dict) -> StiffnessPolicy:
        """From a config table (e.g. ``[monitor]`` with ``policy = "smooth"``)."""
        d = dict(d)
        if "policy" in d:
            d["kind"] = d.pop("policy")
        allowed = {"kind", "k_safe", "k_stiff", "band", "width", "rate"}
        extra = sorted(set(d) - allowed)
        if extra:
            raise ValueError(f"unknown key(s) {extra} in [monitor]; expected some of "
                             f"{sorted(allowed | {'policy'})}")
        return cls(**d)

    def _vector(self, threshold: float) -> np.ndarray:
        return np.array([_KIND[self.kind], self.k_safe, self.k_stiff, self.band, self.width,
                         self.rate, threshold], dtype=np.float64)


@njit(cache=True, error_model="numpy")
def _policy_run(pv, dt, dc, fault, carry, state_out, k_out):
    """Run the policy over n ticks.

    pv: policy vector (kind, k_safe, k_stiff, band, width, rate, df); dt, dc: (n,) s, m;
    fault: (n,) int (0 = none); carry: [detected (0/1), K (nan: no previous tick)], updated
    in place; writes state_out (n,) int (0 safe, 1 detected, 2 fault) and k_out (n,) N/m.
    """
    kind = int(pv[0])
    k_safe = pv[1]
    k_stiff = pv[2]
    band = pv[3]
    width = pv[4]
    rate = pv[5]
    df = pv[6]
    detected = carry[0] != 0.0
    k_prev = carry[1]
    for i in range(dc.shape[0]):
        c = dc[i]
        if fault[i] != 0 or not math.isfinite(c):
            state_out[i] = 2
            detected = True  # after a fault, release only by the normal rule
            target = k_stiff
        else:
            if kind == 1:  # hysteresis
                if detected:
                    detected = not (c > df + band)
                else:
                    detected = c < df
            else:
                detected = c < df
            state_out[i] = 1 if detected else 0
            if kind == 2:  # smooth: smoothstep from df + width (k_safe) to df (k_stiff)
                x = (df + width - c) / width
                if x <= 0.0:
                    target = k_safe
                elif x >= 1.0:
                    target = k_stiff
                else:
                    target = k_safe + (k_stiff - k_safe) * x * x * (3.0 - 2.0 * x)
            else:
                target = k_stiff if detected else k_safe
        if kind == 2 and math.isfinite(k_prev) and state_out[i] != 2:
            step = rate * max(dt[i], 0.0)
            if target > k_prev + step:
                target = k_prev + step
            elif target < k_prev - step:
                target = k_prev - step
        k_out[i] = target
        k_prev = target
    carry[0] = 1.0 if detected else 0.0
    carry[1] = k_prev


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
        One of STATES.
    stiffness_left, stiffness_right : float, N/m
        Commanded Cartesian stiffness per axis.
    fault : str
        Reason of a fault ("" when none), one of FAULTS.
    """

    t: float
    distance: float
    clearance: float
    pair: tuple[int, int]
    state: str
    stiffness_left: float
    stiffness_right: float
    fault: str = ""

    @property
    def safe(self) -> bool:
        """True only if the state is "safe" (never for a fault)."""
        return self.state == "safe"


@dataclass(frozen=True)
class MonitorTrace:
    """The monitor over a recording: arrays of shape (n,) (pair: (n, 2))."""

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

    @property
    def state_names(self) -> np.ndarray:
        """States as strings, shape (n,)."""
        return np.asarray(STATES, dtype=object)[self.state]

    @property
    def fault_names(self) -> np.ndarray:
        """Fault reasons as strings ("" for none), shape (n,)."""
        return np.asarray(FAULTS, dtype=object)[self.fault]


class CollisionMonitor:
    """Checks dc against df each tick and commands the stiffness of both arms.

    Parameters
    ----------
    system : DualArmSystem
    policy : str or StiffnessPolicy
        "paper", "hysteresis", "smooth", or a configured StiffnessPolicy.
    check_limits : bool
        Treat out-of-limit joint angles as a fault (default True).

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
        # dt, dc, fault code, state, stiffness of one tick, reused by every step()
        self._tick_arrays = (np.empty(1), np.empty(1), np.empty(1, dtype=np.int64),
                             np.empty(1, dtype=np.int64), np.empty(1))
        self.reset()

    def reset(self) -> None:
        """Forget the previous tick (hysteresis memory, ramp state, last time)."""
        self._carry = np.array([0.0, np.nan])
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

    def step(self, t: float, q_left, q_right, *, fault: str = "") -> TickResult:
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
        """
        try:
            return self._step(t, q_left, q_right, fault)
        except Exception:  # a monitor never crashes on input: anything unforeseen is a fault
            try:
                tf = float(t)
            except (TypeError, ValueError):
                tf = math.nan
            return self._emit(tf, math.nan, math.nan, (-1, -1), _FAULT_CODE["internal"])

    def _step(self, t, q_left, q_right, fault: str) -> TickResult:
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
        if ql is not None and qr is not None:
            dd, cc, i, j, status, _joint = self._kern.evaluate_one(ql, qr, self._cfg, self._buf)
            if status in (SystemKernel.STATUS_LEFT_NONFINITE,
                          SystemKernel.STATUS_RIGHT_NONFINITE):
                code = code or int(_STATUS_TO_FAULT[status])
            else:
                d, dc, pair = float(dd), float(cc), (int(i), int(j))
                if status:
                    code = code or int(_STATUS_TO_FAULT[status])
        return self._emit(t, d, dc, pair, code)

    def _emit(self, t, d, dc, pair, code) -> TickResult:
        dt = 0.0
        if math.isfinite(t) and math.isfinite(self._t_prev) and t > self._t_prev:
            dt = t - self._t_prev
        if math.isfinite(t) and (not math.isfinite(self._t_prev) or t > self._t_prev):
            self._t_prev = t
        dt1, dc1, code1, state1, k1 = self._tick_arrays
        dt1[0] = dt
        dc1[0] = dc if code == 0 else math.nan
        code1[0] = code
        _policy_run(self._pv, dt1, dc1, code1, self._carry, state1, k1)
        kk = float(k1[0])
        return TickResult(t, d, dc, pair, STATES[state1[0]], kk, kk, FAULTS[code])

    # -- a whole recording ---------------------------------------------------------------
    def run(self, t, q_left, q_right) -> MonitorTrace:
        """Judge a recording, tick by tick, as ``step`` would (continuing its state).

        Parameters
        ----------
        t : array_like, shape (n,), s
        q_left, q_right : array_like, shape (n, 7), rad
            Rows with NaN/inf or out-of-limit angles become faults; they do not raise.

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
        _, outf, outi = self._kern.evaluate(ql, qr, check_limits=self.check_limits)
        status = outi[:, 2]
        # time must be finite and strictly increase from the last good time (as in step);
        # a time fault takes precedence over the kernel's status, as in step
        bad_t = np.empty(n, dtype=np.bool_)
        dt = np.empty(n)
        self._t_prev = float(_time_check(t, self._t_prev, bad_t, dt))
        fault = np.where(bad_t, _FAULT_CODE["time"], _STATUS_TO_FAULT[status])
        dc = np.where(fault == 0, outf[:, 1], np.nan)
        state = np.empty(n, dtype=np.int64)
        k = np.empty(n)
        _policy_run(self._pv, dt, np.ascontiguousarray(dc), fault, self._carry, state, k)
        nonfinite = ((status == SystemKernel.STATUS_LEFT_NONFINITE)
                     | (status == SystemKernel.STATUS_RIGHT_NONFINITE))
        d = np.where(nonfinite, np.nan, outf[:, 0])
        dcv = np.where(nonfinite, np.nan, outf[:, 1])
        pair = np.where(nonfinite[:, None], -1, outi[:, :2])
        wl = np.where(nonfinite[:, None], np.nan, outf[:, 2:5])
        wr = np.where(nonfinite[:, None], np.nan, outf[:, 5:8])
        return MonitorTrace(t=t, distance=d, clearance=dcv, pair=pair, state=state,
                            stiffness_left=k, stiffness_right=k.copy(), fault=fault,
                            left_point=wl, right_point=wr)
