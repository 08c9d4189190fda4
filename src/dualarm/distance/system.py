"""DualArmSystem: two arms in a common base frame, and their minimum distance.

Shape rule: ``q_left`` and ``q_right`` are ``(..., n_left)`` and ``(..., n_right)`` (rad,
or m for prismatic joints; 7 and 7 for the paper's arms) and broadcast against each other
over their leading dimensions; a single configuration of each gives 0-d results.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from dualarm import _aot
from dualarm._checks import as_real_array, check_nonnegative, check_rigid_transform
from dualarm._tolerances import TOL
from dualarm.distance import _layout as KP
from dualarm.distance.shoulders import check_skip_pairs
from dualarm.model.arm import SEGMENTS, Arm
from dualarm.model.links import LinkCapsule
from dualarm.model.plausible import PLAUSIBILITY_NAMES, implausible, waived, waivers_needed

__all__ = ["MODELS", "PAIR_SETS", "DistanceQuery", "DistanceResult", "DistanceSample",
           "DualArmSystem", "SystemKernel", "pair_name"]

#: The distance models: one capsule per key segment (the paper's), or per link.
MODELS: tuple[str, ...] = ("key-segments", "per-link")

#: The paper's 9 pairs (section 3): left BC, CD, DE x right B'C', C'D', D'E'.
PAPER_PAIRS: tuple[tuple[int, int], ...] = tuple((i, j) for i in (1, 2, 3) for j in (1, 2, 3))
#: Every left/right pair but AB-A'B' (both fixed, so their distance never changes).
ALL_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (i, j) for i in range(4) for j in range(4) if (i, j) != (0, 0))
PAIR_SETS: dict[str, tuple[tuple[int, int], ...]] = {"paper": PAPER_PAIRS, "all": ALL_PAIRS}

#: Batches at least this large are split over threads (numba's, or those of the
#: ahead-of-time kernel: dualarm._aot.run_batch).
PARALLEL_MIN = 4096


def pair_name(left_segment: int, right_segment: int) -> str:
    """Name of a pair of key segments, e.g. ``pair_name(2, 2) == "CD – C'D'"``.

    Segment indices 0..3 (AB, BC, CD, DE); ``(-1, -1)``, the pair of a result that is not
    known (a fault tick, a rejected call), has no name: "". Anything else is a
    ValueError."""
    n = len(SEGMENTS)
    if left_segment == -1 and right_segment == -1:
        return ""
    for arg, v in (("left_segment", left_segment), ("right_segment", right_segment)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < n:
            raise ValueError(f"Expected `{arg}` a segment index 0..{n - 1} (or -1 with the "
                             f"other -1: unknown), got {v!r}")
    ls = SEGMENTS[left_segment]
    rs = SEGMENTS[right_segment]
    return f"{ls} – {rs[0]}'{rs[1]}'"


def _segment_label(s: int, right: bool) -> str:
    n = SEGMENTS[s]
    return f"{n[0]}'{n[1]}'" if right else n


class DistanceResult:
    """Minimum distance between the two arms, for each configuration.

    Attributes
    ----------
    distance : ndarray, shape (...), m
        Distance d between the cores of the closest pair: the two segments (key segments,
        or the link capsules' segments), or a segment and a polytope, or two polytopes
        when the per-link model refined the pair (docs/concepts/geometry.md).
    clearance : ndarray, shape (...), m
        dc, a lower bound of the distance between the two arms: d - r_i - r_j for two
        capsules (= d - 2r for one radius), the refined bound for a refined pair. The
        closest pair is the one of smallest dc.
    pair : ndarray, shape (..., 2), int
        (left segment, right segment) of the closest pair in the paper's key segments;
        0 = AB, 1 = BC, 2 = CD, 3 = DE (per-link model: the segments its links belong to).
    elements : ndarray, shape (..., 2), int
        The closest pair in the model's own terms: the key segments again, or (left link,
        right link) indices into ``names`` for the per-link model.
    names : tuple of (tuple of str, tuple of str)
        The model's element names (left, right): "AB".."DE", or the links.
    left_point, right_point : ndarray, shape (..., 3), m
        Witness points on the two cores, in O_base; ``|left - right| = distance``.
    threshold : float, m
        df of the system that computed it.

    For a single configuration ``distance`` and ``clearance`` are NumPy scalars (0-d).
    """

    __slots__ = ("clearance", "distance", "elements", "left_point", "names", "pair",
                 "right_point", "threshold")

    def __init__(self, distance, clearance, pair, left_point, right_point,
                 threshold: float, elements=None, names=None) -> None:
        self.distance = distance
        self.clearance = clearance
        self.pair = pair
        self.left_point = left_point
        self.right_point = right_point
        self.threshold = threshold
        self.elements = pair if elements is None else elements
        self.names = (SEGMENTS, SEGMENTS) if names is None else names

    def __repr__(self) -> str:
        return (f"DistanceResult(distance={self.distance!r}, clearance={self.clearance!r}, "
                f"pair={self.pair!r}, left_point={self.left_point!r}, "
                f"right_point={self.right_point!r}, threshold={self.threshold!r})")

    @property
    def below_threshold(self) -> np.ndarray:
        """dc < df, shape (...), bool; True where dc is not known (NaN): a detection is
        assumed, never a clearance."""
        return ~(np.asarray(self.clearance) >= self.threshold)

    @property
    def pair_names(self) -> np.ndarray | str:
        """Names of the closest pairs in the paper's key segments, e.g. "CD – C'D'" (str
        for a single configuration)."""
        pair = np.asarray(self.pair)
        names = np.vectorize(pair_name, otypes=[object])(pair[..., 0], pair[..., 1])
        return str(names) if names.ndim == 0 else names

    @property
    def element_names(self) -> np.ndarray | str:
        """Names of the closest pairs in the model's own terms: "CD – C'D'" for the
        key-segment model, the links for the per-link model, e.g. "link_5 – link_6'"
        (the right arm's element primed; str for a single configuration)."""
        left, right = self.names
        el = np.asarray(self.elements)

        def one(i, j):
            if i < 0 or j < 0:
                return ""
            if left is SEGMENTS and right is SEGMENTS:
                return pair_name(i, j)
            return f"{left[i]} – {right[j]}'"
        names = np.vectorize(one, otypes=[object])(el[..., 0], el[..., 1])
        return str(names) if names.ndim == 0 else names


_F64 = np.dtype(np.float64)
_NDARRAY = np.ndarray
_new_result = object.__new__


def _as_float(x, name: str, n: int = 7) -> np.ndarray:
    return as_real_array(x, name, what=f", shape (..., {n}), rad")


def _check_pairs(pairs) -> tuple[tuple[int, int], ...]:
    if isinstance(pairs, str):
        if pairs not in PAIR_SETS:
            raise ValueError(f"Expected `pairs` to be one of {sorted(PAIR_SETS)} or a list of "
                             f"(left, right) segment indices, got {pairs!r}")
        return PAIR_SETS[pairs]
    try:
        out = tuple((int(i), int(j)) for i, j in pairs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `pairs` to be a list of (left, right) segment indices, "
                         f"got {pairs!r}") from exc
    if not out or any(not (0 <= i < 4 and 0 <= j < 4) for i, j in out):
        raise ValueError(f"Expected `pairs` to be a non-empty list of index pairs in 0..3, "
                         f"got {out}")
    return out


def _check_radius(radius) -> tuple[float | np.ndarray, np.ndarray]:
    arr = np.asarray(radius, dtype=np.float64) if not np.isscalar(radius) else None
    if arr is None or arr.ndim == 0:
        r = check_nonnegative(radius, "radius")
        return r, np.full((2, 4), r)
    if arr.shape != (2, 4):
        raise ValueError("Expected `radius` to be a number or have shape (2, 4) (left and "
                         f"right radii of segments AB, BC, CD, DE), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"Expected every `radius` to be finite and >= 0, got {arr.tolist()}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr, arr


def _check_plausible(system: DualArmSystem, allow) -> frozenset[str]:
    """The names of ``allow`` (checked), after refusing a value beyond its plausibility
    bound (:func:`dualarm.model.plausible.implausible`) whose name it does not have."""
    if isinstance(allow, str):
        allow = (allow,)
    try:
        names = frozenset(allow)
    except TypeError:
        raise ValueError("Expected `allow_out_of_range` to be a collection of names, got "
                         f"{type(allow).__name__}") from None
    unknown = sorted(str(n) for n in names - set(PLAUSIBILITY_NAMES))
    if unknown:
        raise ValueError(f"`allow_out_of_range`: unknown name(s) {unknown} (the names: "
                         f"{', '.join(PLAUSIBILITY_NAMES)})")
    bad = {n: why for n, why in implausible(system).items() if not waived(n, names)}
    if bad:   # every one at once, in one line
        raise ValueError("; ".join(bad.values()) + f"; pass allow_out_of_range="
                         f"{sorted(bad)!r} to accept {'it' if len(bad) == 1 else 'them'}")
    return names


class DistanceSample:
    """The minimum distance of one configuration, as :class:`DistanceQuery` writes it.

    One record per query, overwritten by every call (copy what you keep).

    Attributes
    ----------
    distance : float, m
        d of the closest pair (as :attr:`DistanceResult.distance`).
    clearance : float, m
        dc of the closest pair (as :attr:`DistanceResult.clearance`).
    pair : ndarray, shape (2,), int64, read-only
        (left key segment, right key segment) of the closest pair.
    elements : ndarray, shape (2,), int64, read-only
        The closest pair in the model's own terms (key segments, or link indices).
    left_point, right_point : ndarray, shape (3,), m
        Witness points in O_base: views into the query's buffer, rewritten in place.
    threshold : float, m
        df of the system.
    """

    __slots__ = ("clearance", "distance", "elements", "left_point", "pair", "right_point",
                 "threshold")

    @property
    def below_threshold(self) -> bool:
        """dc < df; True when dc is not known (NaN, as after a rejected call): a detection
        is assumed, never a clearance."""
        return not self.clearance >= self.threshold

    def __repr__(self) -> str:
        return (f"DistanceSample(distance={self.distance!r}, clearance={self.clearance!r}, "
                f"pair={self.pair.tolist()!r}, elements={self.elements.tolist()!r}, "
                f"left_point={self.left_point.tolist()!r}, "
                f"right_point={self.right_point.tolist()!r})")


class DistanceQuery:
    """Minimum distance of one configuration at a time into preallocated outputs: the
    control loop's call (``DualArmSystem.distance_query``).

    ``query.run(q_left, q_right)`` (or ``query(q_left, q_right)``) runs the compiled
    single-configuration kernel (exact method) with a buffer allocated once and returns
    :attr:`result`, the same :class:`DistanceSample` every call, rewritten in place; no
    array is allocated per call. The values are those of ``system.min_distance(q_left,
    q_right, check_limits=check_limits)``, bit for bit. Options (keyword-only, fixed for the
    query): ``check_limits`` and ``skip_checks`` (:meth:`DualArmSystem.distance_query`).
    """

    __slots__ = ("_buf", "_cfg", "_fn", "_nl", "_none", "_nr", "_result", "_skip", "_system",
                 "_views")

    def __init__(self, system: DualArmSystem, *, check_limits: bool = True,
                 skip_checks: bool = False) -> None:
        kern = system.kernel
        self._system = system
        self._cfg = kern.single_config(check_limits=check_limits)
        self._buf = kern.new_buffer()
        self._fn = kern.evaluate_one
        self._nl = (kern.n_left,)
        self._nr = (kern.n_right,)
        self._skip = bool(skip_checks)
        self._views = system._pair_view_list
        r = DistanceSample()
        self._none = np.full(2, -1, dtype=np.int64)
        self._none.flags.writeable = False
        r.left_point = self._buf[2:5]
        r.right_point = self._buf[5:8]
        r.threshold = system.threshold
        self._result = r
        self._unknown()

    @property
    def result(self) -> DistanceSample:
        """The record every call rewrites. The query owns it: its fields are for reading (a
        write to ``distance``, ``clearance`` or a witness point is not checked, and lasts
        only until the next call); copy what you keep."""
        return self._result

    @property
    def skip_checks(self) -> bool:
        """True: the Python-level argument checks are skipped (the kernel's are not); set
        when the query is made (``system.distance_query(skip_checks=True)``)."""
        return self._skip

    def _unknown(self) -> None:
        """:attr:`result` as after a rejected call: d, dc and the witness points NaN, the
        pair and elements (-1, -1)."""
        r = self._result
        r.distance = r.clearance = math.nan
        r.pair = r.elements = self._none
        self._buf[2:8] = math.nan

    def run(self, q_left, q_right) -> DistanceSample:
        """The minimum distance of one configuration into :attr:`result` (returned).

        After a raise, :attr:`result` is unknown, never the previous call's: d, dc and
        the witness points NaN, the pair and elements (-1, -1).

        Parameters
        ----------
        q_left, q_right : ndarray, shape (n_left,), (n_right,), float64, rad (m for
            prismatic joints); any strides (array_like without ``skip_checks``).

        Returns
        -------
        DistanceSample
            :attr:`result`, rewritten: d, dc (m), the pair, the witness points (m, O_base).

        Raises
        ------
        ValueError
            NaN/inf in either vector, or (with ``check_limits``) a joint outside its
            limits, whatever ``skip_checks`` says (the kernel reports it); without
            ``skip_checks`` also a vector of the wrong shape or not numeric.
        TypeError
            With ``skip_checks``: an argument that is not a 1-d float64 NumPy array
            (nothing is converted; the kernel checks the lengths).
        """
        if self._skip:  # only what keeps the compiled call memory-safe: 1-d float64 arrays
            if not (q_left.__class__ is _NDARRAY is q_right.__class__
                    and q_left.dtype is _F64 is q_right.dtype and q_left.ndim == 1 == q_right.ndim):
                self._unknown()
                raise TypeError("Expected `q_left` and `q_right` to be 1-d float64 NumPy "
                                "arrays (skip_checks=True converts nothing)")
        else:
            try:
                if not (q_left.__class__ is _NDARRAY and q_left.dtype is _F64):
                    q_left = _as_float(q_left, "q_left", self._nl[0])
                if not (q_right.__class__ is _NDARRAY and q_right.dtype is _F64):
                    q_right = _as_float(q_right, "q_right", self._nr[0])
                if q_left.shape != self._nl:
                    raise ValueError(f"Expected `q_left` to have shape {self._nl}, got "
                                     f"{q_left.shape}")
                if q_right.shape != self._nr:
                    raise ValueError(f"Expected `q_right` to have shape {self._nr}, got "
                                     f"{q_right.shape}")
            except ValueError:
                self._unknown()
                raise
        d, dc, i, j, status, joint = self._fn(q_left, q_right, self._cfg, self._buf)
        r = self._result
        if status:
            self._unknown()
            self._system._raise_status(np.array([[i, j, status, joint]]), ())
        r.distance = d
        r.clearance = dc
        r.pair, r.elements = self._views[i][j]
        return r

    #: ``query(q_left, q_right)`` is ``query.run(q_left, q_right)`` (``run`` is the faster
    #: call in CPython, about 0.3 µs less).
    __call__ = run


#: The kernel's key-point output when none is wanted (no rows: never written; writable,
#: as the compiled signature asks).
_NO_KEY_POINTS = np.empty((0, 2, 5, 3))

class SystemKernel:
    """The compiled kernel of one :class:`DualArmSystem`: the one internal interface that
    the monitor, replay, plots and the service use (``system.kernel``).

    Everything is float64 and allocation-free where it says so. ``n_left``, ``n_right``
    are the arms' joint counts. Status codes (``STATUS_*``): 0 ok, 1 left non-finite,
    2 right non-finite, 3 left out of limits, 4 right out of limits.
    """

    STATUS_OK = KP.STATUS_OK
    STATUS_LEFT_NONFINITE = KP.STATUS_LEFT_NONFINITE
    STATUS_RIGHT_NONFINITE = KP.STATUS_RIGHT_NONFINITE
    STATUS_LEFT_LIMIT = KP.STATUS_LEFT_LIMIT
    STATUS_RIGHT_LIMIT = KP.STATUS_RIGHT_LIMIT

    def __init__(self, left: Arm, right: Arm, base_left, base_right,
                 layouts: tuple[KP.ArmLayout, KP.ArmLayout],
                 pairs: tuple[tuple[int, int], ...], *, limit: float = math.inf) -> None:
        self.n_left = left.n_joints
        self.n_right = right.n_joints
        pairs = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
        self._params = KP.pack_params(left, right, base_left, base_right, layouts,
                                      TOL.joint_limit, len(pairs), limit=limit)
        self._pairs = np.ascontiguousarray(KP.pair_table(self._params, pairs))
        #: float64 values of a buffer for :attr:`evaluate_one`.
        self.buffer_size = int(self._params[KP.H_BUFFER])
        self._single = {
            flag: KP.pack_single(self._params, self._pairs,
                                 np.array([0, 1, 1, int(flag)], dtype=np.int64))
            for flag in (False, True)}

    @property
    def evaluate_one(self):
        """The compiled single-configuration call: ``evaluate_one(ql, qr, config, buffer)``
        with ql (n_left,), qr (n_right,) float64 (any strides), ``config =
        single_config(...)`` and ``buffer = new_buffer()``; returns (d, dc, left element,
        right element, status, joint) and leaves d, dc, left witness, right witness in
        ``buffer[0:8]``. Allocates nothing: the monitor's tick. The ahead-of-time build
        when it matches the installed sources, else numba's JIT (``dualarm.kernel_info()``);
        both give the same bits."""
        return _aot.kernels().evaluate_one

    def single_config(self, *, check_limits: bool = True) -> np.ndarray:
        """The packed constants of :attr:`evaluate_one` (do not modify)."""
        return self._single[bool(check_limits)]

    def new_buffer(self) -> np.ndarray:
        """A scratch/result buffer for :attr:`evaluate_one`, shape (buffer_size,)."""
        return np.empty(self.buffer_size)

    def evaluate(self, ql: np.ndarray, qr: np.ndarray, *, method: str = "exact", m: int = 1,
                 n: int = 1, check_limits: bool = True, key_points: np.ndarray | None = None
                 ) -> tuple[tuple[int, ...], np.ndarray, np.ndarray]:
        """Run the kernel on float arrays ql (..., n_left), qr (..., n_right) (broadcast);
        no error is raised for bad rows (their status says why).

        ``key_points``, if given, is a preallocated output of shape (N, 2, 5, 3), float64,
        C-contiguous: it receives both arms' key points A..E (m, O_base; ``[:, 0]`` left,
        ``[:, 1]`` right) from the kinematics the distance uses, the same bits as
        :meth:`key_points` (NaN for an arm whose angles are not finite, no limit check).

        Returns
        -------
        shape : tuple
            The broadcast batch shape (``()`` for one configuration).
        outf : ndarray, shape (N, 8)
            d, dc (m), left witness xyz, right witness xyz (m, O_base); NaN for non-finite
            rows.
        outi : ndarray, shape (N, 4), int64
            left element, right element (-1 for non-finite rows), status, joint (1-based
            joint out of limits, 0 if none).
        """
        nl, nr = self.n_left, self.n_right
        if ql.shape == (nl,) and qr.shape == (nr,):
            shape: tuple[int, ...] = ()
            ql2 = ql.reshape(1, nl)
            qr2 = qr.reshape(1, nr)
        else:
            if ql.ndim == 0 or ql.shape[-1] != nl:
                raise ValueError(f"Expected `q_left` to have shape (..., {nl}), got {ql.shape}")
            if qr.ndim == 0 or qr.shape[-1] != nr:
                raise ValueError(f"Expected `q_right` to have shape (..., {nr}), got "
                                 f"{qr.shape}")
            try:
                shape = np.broadcast_shapes(ql.shape[:-1], qr.shape[:-1])
            except ValueError as exc:
                raise ValueError(f"Expected `q_left` {ql.shape} and `q_right` {qr.shape} to "
                                 "broadcast over their leading dimensions") from exc
            ql2 = np.broadcast_to(ql, (*shape, nl)).reshape(-1, nl)
            qr2 = np.broadcast_to(qr, (*shape, nr)).reshape(-1, nr)
        ql2 = np.ascontiguousarray(ql2, dtype=np.float64)
        qr2 = np.ascontiguousarray(qr2, dtype=np.float64)
        if method == "exact":
            ints = np.array([0, 1, 1, int(bool(check_limits))], dtype=np.int64)
        elif method == "sampled":
            from dualarm.distance.segment import _check_parts

            ints = np.array([1, _check_parts(m, "m"), _check_parts(n, "n"),
                             int(bool(check_limits))], dtype=np.int64)
        else:
            raise ValueError(f"Expected `method` to be 'exact' or 'sampled', got {method!r}")
        N = ql2.shape[0]
        if key_points is None:
            outk = _NO_KEY_POINTS
        else:
            outk = key_points
            if not (isinstance(outk, np.ndarray) and outk.dtype == np.float64
                    and outk.shape == (N, 2, 5, 3) and outk.flags.c_contiguous
                    and outk.flags.writeable):
                raise ValueError(f"Expected `key_points` to be a writable C-contiguous float64 "
                                 f"array of shape ({N}, 2, 5, 3), got "
                                 f"{getattr(outk, 'dtype', type(outk).__name__)} "
                                 f"{getattr(outk, 'shape', '')}")
        outf = np.empty((N, 8))
        outi = np.empty((N, 4), dtype=np.int64)
        fn = _aot.batch_kernel()
        if fn is not None:  # ahead of time: threads of its own, no numba
            _aot.run_batch(fn, ql2, qr2, self._params, self._pairs, ints, outf, outi, outk,
                           threads=_aot.batch_threads() if N >= PARALLEL_MIN else 1)
            return shape, outf, outi
        from dualarm.distance import _kernels as K  # numba's JIT

        run = K.evaluate_parallel if N >= PARALLEL_MIN else K.evaluate_serial
        run(ql2, qr2, self._params, self._pairs, ints, outf, outi, outk)
        return shape, outf, outi

    def key_points(self, side: str, q: np.ndarray) -> np.ndarray:
        """Key points A..E of one arm ("left" or "right") in O_base, no limit check.

        q : float array, shape (N, n_side). Returns (N, 5, 3) m; NaN rows where q is not
        finite.
        """
        k = 0 if side == "left" else 1
        flat = np.ascontiguousarray(q, dtype=np.float64)
        nj = self.n_left if k == 0 else self.n_right
        if flat.ndim != 2 or flat.shape[1] != nj:
            raise ValueError(f"Expected `q_{side}` to have shape (N, {nj}), got {flat.shape}")
        kp = np.empty((flat.shape[0], 5, 3))
        _aot.kernels().key_points_serial(flat, self._params, k, kp)
        return kp


def _check_links(links, left: Arm, right: Arm) -> tuple[tuple, tuple]:
    try:
        ll, rl = (tuple(x) for x in links)
    except (TypeError, ValueError):
        raise ValueError("Expected `links` to be (left capsules, right capsules), each a "
                         "sequence of LinkCapsule") from None
    for caps, arm in ((ll, left), (rl, right)):
        if not caps:
            raise ValueError(f"the {arm.name} arm's `links` is empty")
        frames = {lk.name: lk.frame for lk in arm.links}
        names = set()
        for c in caps:
            if not isinstance(c, LinkCapsule):
                raise ValueError(f"Expected `links` of LinkCapsule, got {type(c).__name__}")
            if not 0 <= c.frame <= arm.n_joints + 1:
                raise ValueError(f"the {arm.name} arm's link {c.link!r} is in frame {c.frame}; "
                                 f"the arm has frames 0..{arm.n_joints + 1}")
            if c.link in names:
                raise ValueError(f"the {arm.name} arm's link {c.link!r} is given twice")
            if frames and frames.get(c.link, c.frame) != c.frame:
                raise ValueError(f"the {arm.name} arm's link {c.link!r} is in frame "
                                 f"{frames[c.link]} of the arm, not {c.frame}")
            if frames and c.link not in frames and c.hull is not None:
                # a capsule-only link the URDF does not have is a shape without a mesh
                # (a handle, geometry.links.handle_link); one with a polytope was fitted
                # to a mesh, so its name must be the URDF's
                raise ValueError(f"the {arm.name} arm has no link {c.link!r} (its links: "
                                 f"{', '.join(frames)})")
            names.add(c.link)
    return ll, rl


def _check_skip_pairs(skip) -> tuple[tuple[str, str], ...]:
    """``skip_pairs`` as a tuple of (left link, right link) name pairs, in the order given,
    without repeats."""
    if isinstance(skip, (str, bytes)):
        raise ValueError(f"Expected `skip_pairs` to be a list of [left link, right link] "
                         f"names, got {skip!r}")
    try:
        rows = [tuple(p) for p in skip]
    except TypeError:
        raise ValueError(f"Expected `skip_pairs` to be a list of [left link, right link] "
                         f"names, got {skip!r}") from None
    for p in rows:
        if len(p) != 2 or not all(isinstance(n, str) and n for n in p):
            raise ValueError(f"Expected each of `skip_pairs` to be [left link, right link] "
                             f"(two names), got {list(p)!r}")
    return tuple(dict.fromkeys(rows))


def _link_layout(arm: Arm, caps: tuple) -> KP.ArmLayout:
    """Kernel layout of the per-link model of one arm: each capsule's ends, then A..E."""
    pts, els = [], []
    for c in caps:
        pts.append((int(c.frame), np.asarray(c.start, dtype=np.float64)))
        pts.append((int(c.frame), np.asarray(c.end, dtype=np.float64)))
        els.append(KP.Element(a=len(pts) - 2, b=len(pts) - 1, radius=float(c.radius),
                              hull=c.hull, frame=int(c.frame), eta=float(c.hull_slack),
                              segment=int(c.segment)))
    k0 = len(pts)
    pts.extend((int(f), np.asarray(o, dtype=np.float64))
               for f, o in zip(arm.key_frames, arm.key_offsets, strict=True))
    return KP.ArmLayout(points=tuple(pts), key=tuple(range(k0, k0 + 5)), elements=tuple(els))


class DualArmSystem:
    """Two arms in a common base frame O_base, and the model of their distance.

    Parameters
    ----------
    left, right : Arm
        The two arms (any chains with key points; the paper's are 7-DOF DH arms).
    base_left, base_right : array_like, shape (4, 4)
        Rigid transforms O_base -> each arm's own base frame (the paper's full
        T_base^L T_L^L0 of eqs. 1-4).
    radius : float or array_like, shape (2, 4), m
        Compensation radius r (dc = d - 2r), or one radius per segment (left AB..DE, right
        A'B'..D'E'), giving dc = d - r_i - r_j.
    threshold : float, m
        df: a configuration with dc < df is a detection.
    pairs : "paper", "all" or sequence of (int, int)
        Which (left segment, right segment) pairs are checked. "paper" is the paper's 9
        pairs; "all" every pair but AB-A'B'.
    links : (sequence of LinkCapsule, sequence of LinkCapsule), optional
        The per-link model (:func:`dualarm.geometry.links.fit_links`): dc is then taken
        over every pair of a left and a right link but those of two links fixed to the
        bases (frame 0; their distance is a constant of the mounting) and those of
        ``skip_pairs``, and ``radius`` and
        ``pairs`` describe only the key segments that names and views still use.
    refine_band : float, m
        Per-link model: a pair with a polytope is refined (its exact polytope distance,
        GJK) when its capsule clearance is below df + ``refine_band``; dc is then exact to
        the polytopes up to df + ``refine_band`` and the capsule bound above
        (docs/concepts/geometry.md). ``inf`` (default): always.
    skip_pairs : sequence of (str, str), optional
        Per-link model: (left link, right link) names of pairs that are not checked
        either. Only shoulder pairs may be left out, those whose distance only the
        rotation about AB / A'B' changes (:func:`dualarm.distance.shoulders.shoulder_frames`;
        on the LBR iiwa joint 1), and only when their distance over the joint limits is
        proven above ``threshold`` (:func:`dualarm.distance.shoulders.check_skip_pairs`;
        the bounds are in :attr:`skipped`): ValueError otherwise, so no pair that could be
        nearer than df is ever out of dc. Default none. A key-segment system has none
        (ValueError when given).
    allow_out_of_range : collection of str, optional
        Values beyond the plausibility bounds of :mod:`dualarm.model.plausible` (an arm
        longer than 5 m, a base more than 5 m from O_base, a radius above 0.5 m, df above
        1 m, DH angles or revolute joint limits beyond a full turn) are refused as unit
        mistakes (millimetres for metres, degrees for radians) unless named here:
        ``"left"``, ``"right"``, ``"base_left"``, ``"base_right"``, ``"mounting"`` (both
        bases), ``"radius"``, ``"threshold"``, ``"links"`` (a per-link system's capsules).
        Kept by :meth:`replace`. A monitor (:class:`dualarm.monitor.CollisionMonitor`) of
        the system also refuses r or df below 0.02 m unless they are named here.
    """

    def __init__(self, *, left: Arm, right: Arm, base_left, base_right, radius=0.0,
                 threshold: float = 0.0, pairs: str | Iterable = "paper", links=None,
                 refine_band: float = math.inf, skip_pairs: Iterable = (),
                 allow_out_of_range: Iterable[str] = ()) -> None:
        for arm, nm in ((left, "left"), (right, "right")):
            if not isinstance(arm, Arm):
                raise ValueError(f"Expected `{nm}` to be an Arm, got {type(arm).__name__}")
        self._left = left
        self._right = right
        self._base_left = check_rigid_transform(base_left, "base_left").copy()
        self._base_right = check_rigid_transform(base_right, "base_right").copy()
        self._base_left.setflags(write=False)
        self._base_right.setflags(write=False)
        self._radius, self._radii = _check_radius(radius)
        self._threshold = check_nonnegative(threshold, "threshold")
        self._pairs_spec = pairs if isinstance(pairs, str) else None
        self._pairs = _check_pairs(pairs)
        if isinstance(refine_band, bool) or not isinstance(refine_band, (int, float)) or not (
                refine_band >= 0):
            raise ValueError(f"Expected `refine_band` to be a number >= 0 (m) or inf, got "
                             f"{refine_band!r}")
        self._refine_band = float(refine_band)
        skip = _check_skip_pairs(skip_pairs)
        skipped = ()
        if links is None:
            if skip:
                raise ValueError("`skip_pairs` names link pairs of the per-link model; this "
                                 "system has no `links` (key segments: use `pairs`)")
            self._links = None
            layouts = (KP.key_segment_layout(left, self._radii[0]),
                       KP.key_segment_layout(right, self._radii[1]))
            kpairs = self._pairs
            self._names = (SEGMENTS, SEGMENTS)
            seg_l = seg_r = np.arange(4)
        else:
            self._links = _check_links(links, left, right)
            ll, rl = self._links
            layouts = (_link_layout(left, ll), _link_layout(right, rl))
            lnames = [c.link for c in ll]
            rnames = [c.link for c in rl]
            for a, b in skip:
                if a not in lnames or b not in rnames:
                    side, name, names = (("left", a, lnames) if a not in lnames
                                         else ("right", b, rnames))
                    raise ValueError(f"`skip_pairs` [{a!r}, {b!r}]: the {side} arm has no "
                                     f"link {name!r} (its links: {', '.join(names)})")
            skipped = check_skip_pairs(left, right, self._base_left, self._base_right,
                                       (ll, rl), skip, self._threshold)
            kpairs = tuple((i, j) for i in range(len(ll)) for j in range(len(rl))
                           if not (ll[i].frame == 0 and rl[j].frame == 0)
                           and (lnames[i], rnames[j]) not in skip)
            if not kpairs:
                raise ValueError("no pair of links is left to check (every pair is fixed to "
                                 "the bases or in `skip_pairs`)")
            self._names = (tuple(c.link for c in ll), tuple(c.link for c in rl))
            seg_l = np.array([c.segment for c in ll])
            seg_r = np.array([c.segment for c in rl])
        self._allow = _check_plausible(self, allow_out_of_range)
        self._skip_pairs = skip
        self._skipped = skipped
        self._element_pairs = kpairs
        self._seg_l = np.array(seg_l, dtype=np.int64)
        self._seg_r = np.array(seg_r, dtype=np.int64)
        self._seg_l.setflags(write=False)
        self._seg_r.setflags(write=False)
        limit = self._threshold + self._refine_band
        self._kernel = SystemKernel(left, right, self._base_left, self._base_right, layouts,
                                    kpairs, limit=limit)
        self._nl = left.n_joints
        self._nr = right.n_joints
        # single-configuration fast path: constants packed once, per check_limits value
        self._single = self._kernel._single
        self._n_right_el = len(self._names[1])
        self._pair_views = {}
        for i, j in kpairs:
            v = np.array([self._seg_l[i], self._seg_r[j]], dtype=np.int64)
            e = np.array([i, j], dtype=np.int64)
            v.setflags(write=False)
            e.setflags(write=False)
            self._pair_views[self._n_right_el * i + j] = (v, e)
        # the same views by [left element][right element], for DistanceQuery
        self._pair_view_list = [[self._pair_views.get(self._n_right_el * i + j)
                                 for j in range(self._n_right_el)]
                                for i in range(len(self._names[0]))]

    # -- description ---------------------------------------------------------------------
    left = property(lambda self: self._left, doc="The left Arm.")
    right = property(lambda self: self._right, doc="The right Arm.")
    base_left = property(lambda self: self._base_left, doc="O_base -> left base, (4, 4).")
    base_right = property(lambda self: self._base_right, doc="O_base -> right base, (4, 4).")
    radius = property(lambda self: self._radius, doc="r (m), a float or a (2, 4) array.")
    threshold = property(lambda self: self._threshold, doc="df (m).")
    allow_out_of_range = property(
        lambda self: self._allow,
        doc="The names whose plausibility bounds this system waives (frozenset of str).")
    pairs = property(lambda self: self._pairs,
                     doc="The (left, right) key-segment pairs of the key-segment model "
                         "(checked by it; the per-link model checks ``element_pairs``).")
    radii = property(lambda self: self._radii, doc="Per-segment radii, (2, 4), m.")
    model = property(lambda self: "key-segments" if self._links is None else "per-link",
                     doc="The distance model, one of MODELS.")
    links = property(lambda self: self._links,
                     doc="(left, right) tuples of LinkCapsule of the per-link model, or None.")
    refine_band = property(lambda self: self._refine_band,
                           doc="m: per-link pairs are refined below df + refine_band.")
    element_names = property(lambda self: self._names,
                             doc="(left, right) names of the model's elements: the key "
                                 "segments or the links.")
    element_pairs = property(lambda self: self._element_pairs,
                             doc="The checked (left element, right element) pairs.")
    skip_pairs = property(lambda self: self._skip_pairs,
                          doc="Per-link model: the (left link, right link) names of the "
                              "pairs left out besides those fixed to the bases (a tuple, "
                              "empty for none).")
    skipped = property(lambda self: self._skipped,
                       doc="Per-link model: a ShoulderPair (dualarm.distance.shoulders) per "
                           "pair of ``skip_pairs`` that is not fixed to both bases, with the "
                           "proven lower bound of its distance over the joint limits, which "
                           "is above df (a tuple, empty for none).")
    element_segments = property(lambda self: (self._seg_l, self._seg_r),
                                doc="(left, right) int arrays: the key segment (0..3) of "
                                    "each element (the identity for the key-segment "
                                    "model).")
    kernel = property(lambda self: self._kernel,
                      doc="The compiled kernel (SystemKernel): internal interface for the "
                          "monitor, replay, plots and the service.")

    @classmethod
    def paper(cls, **overrides) -> DualArmSystem:
        """The paper's system: two LBR iiwa 7 R800, mounting and values of
        docs/concepts/model.md.

        Keyword arguments override any constructor argument.
        """
        from dualarm.model import paper as P

        T_l, T_r = P.paper_base_transforms()
        kw = dict(left=P.iiwa7(name="left"), right=P.iiwa7(name="right"), base_left=T_l,
                  base_right=T_r, radius=P.PAPER_RADIUS, threshold=P.PAPER_THRESHOLD,
                  pairs="paper")
        kw.update(overrides)
        return cls(**kw)

    def with_waivers_needed(self, computed: Iterable[str]) -> DualArmSystem:
        """A copy whose waivers of the names in ``computed`` are exactly those its values
        need (:func:`dualarm.model.plausible.waivers_needed`), the others as they are: for
        values that are computed, not typed (a fit's proven radii: ``("radius",
        "links")``). Build it with those names waived first."""
        computed = frozenset(computed)
        need = (self._allow - computed) | (frozenset(waivers_needed(self)) & computed)
        return self if need == self._allow else self.replace(allow_out_of_range=need)

    def replace(self, **overrides) -> DualArmSystem:
        """A copy with some constructor arguments replaced. ``skip_pairs`` is kept (its
        link names must be in new ``links``) unless ``links=None`` makes a key-segment
        system, which has none."""
        kw = dict(left=self._left, right=self._right, base_left=self._base_left,
                  base_right=self._base_right, radius=self._radius,
                  threshold=self._threshold,
                  pairs=self._pairs_spec if self._pairs_spec else self._pairs,
                  links=self._links, refine_band=self._refine_band,
                  skip_pairs=self._skip_pairs, allow_out_of_range=self._allow)
        if "links" in overrides and overrides["links"] is None:
            kw["skip_pairs"] = ()
        kw.update(overrides)
        return DualArmSystem(**kw)

    def __repr__(self) -> str:
        if self._links is not None:
            skip = f", skip_pairs={len(self._skip_pairs)}" if self._skip_pairs else ""
            return (f"DualArmSystem(model='per-link', links={len(self._links[0])} + "
                    f"{len(self._links[1])}, threshold={self._threshold!r}, "
                    f"refine_band={self._refine_band!r}{skip})")
        return (f"DualArmSystem(radius={self._radius!r}, threshold={self._threshold!r}, "
                f"pairs={self._pairs_spec or list(self._pairs)!r})")

    # -- kinematics ----------------------------------------------------------------------
    def key_points(self, q_left, q_right, *, check_limits: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Key points A..E of both arms in O_base, each arm on its own (the two batch
        shapes need not match: they are not broadcast against each other).

        Parameters
        ----------
        q_left, q_right : array_like, shape (..., n_left), (..., n_right), rad

        Returns
        -------
        left, right : ndarray, shape (..., 5, 3), m
        """
        return (self._arm_key_points("left", q_left, check_limits=check_limits),
                self._arm_key_points("right", q_right, check_limits=check_limits))

    def _arm_key_points(self, side: str, q, *, check_limits: bool = True) -> np.ndarray:
        """Key points A..E of one arm ("left" or "right") in O_base, (..., 5, 3) m."""
        arm = self._left if side == "left" else self._right
        q = arm.check_q(q, check_limits=check_limits, name=f"q_{side}")
        kp = self._kernel.key_points(side, q.reshape(-1, arm.n_joints))
        return kp.reshape(*q.shape[:-1], 5, 3)

    # -- distance ------------------------------------------------------------------------
    def min_distance(self, q_left, q_right, *, method: str = "exact", m: int = 100,
                     n: int = 100, check_limits: bool = True) -> DistanceResult:
        """Minimum distance between the two arms (their key segments' capsules, or their
        links for the per-link model).

        Parameters
        ----------
        q_left, q_right : array_like, shape (..., n_left), (..., n_right), rad (m for
            prismatic joints)
            Joint values; broadcast against each other.
        method : "exact" or "sampled"
            Exact closed form, or the paper's sampled method (eqs. 8-10) with ``m`` and ``n``
            parts on the left and right segment.
        check_limits : bool
            Reject joint angles outside the limits (by more than ``TOL.joint_limit``).

        Returns
        -------
        DistanceResult
            Arrays of shape (...) (0-d for one configuration).

        Raises
        ------
        ValueError
            Wrong shapes, NaN/inf, or (with ``check_limits``) a joint outside its limits.
        """
        # float64 arrays pass as they are (the common case in a control loop)
        ql = q_left if (q_left.__class__ is np.ndarray and q_left.dtype is _F64) \
            else _as_float(q_left, "q_left", self._nl)
        qr = q_right if (q_right.__class__ is np.ndarray and q_right.dtype is _F64) \
            else _as_float(q_right, "q_right", self._nr)
        if ql.shape == (self._nl,) and qr.shape == (self._nr,) and method == "exact":
            # low-latency path for the control loop: one compiled call that allocates
            # nothing, the result's arrays are views into one buffer
            w = np.empty(self._kernel.buffer_size)
            d, dc, i, j, status, joint = _aot.kernels().evaluate_one(
                ql, qr, self._single[bool(check_limits)], w)
            if status:
                self._raise_status(np.array([[i, j, status, joint]]), ())
            res = _new_result(DistanceResult)  # slots set directly: no __init__ call
            res.distance = np.float64(d)
            res.clearance = np.float64(dc)
            res.pair, res.elements = self._pair_views[self._n_right_el * i + j]
            res.names = self._names
            res.left_point = w[2:5]
            res.right_point = w[5:8]
            res.threshold = self._threshold
            return res
        shape, outf, outi = self._kernel.evaluate(ql, qr, method=method, m=m, n=n,
                                                  check_limits=check_limits)
        status = outi[:, 2]
        if status.any():
            self._raise_status(outi, shape)
        elements = outi[:, :2]
        if self._links is None:
            pair = elements
        else:
            pair = np.stack([self._seg_l[elements[:, 0]], self._seg_r[elements[:, 1]]], axis=1)
        if shape == ():  # NumPy scalars, as the fast path gives
            return DistanceResult(outf[0, 0], outf[0, 1], pair[0], outf[0, 2:5],
                                  outf[0, 5:8], self._threshold, elements=elements[0],
                                  names=self._names)
        return DistanceResult(
            distance=outf[:, 0].reshape(shape),
            clearance=outf[:, 1].reshape(shape),
            pair=pair.reshape(*shape, 2),
            left_point=outf[:, 2:5].reshape(*shape, 3),
            right_point=outf[:, 5:8].reshape(*shape, 3),
            threshold=self._threshold, elements=elements.reshape(*shape, 2),
            names=self._names)

    def distance_query(self, *, check_limits: bool = True,
                       skip_checks: bool = False) -> DistanceQuery:
        """A preallocated single-configuration query: ``query.run(q_left, q_right)`` returns
        the minimum distance (exact method) into one :class:`DistanceSample` that every
        call rewrites, with no per-call allocation (see :class:`DistanceQuery`).

        Parameters
        ----------
        check_limits : bool
            Reject joint values outside the limits (by more than ``TOL.joint_limit``).
        skip_checks : bool
            Skip the Python-level conversion and shape checks: the caller passes 1-d float64
            NumPy arrays of lengths n_left and n_right (anything else raises TypeError; a
            wrong length raises ValueError from the kernel). The kernel still checks NaN/inf
            and the limits, and a bad configuration still raises.

        Examples
        --------
        >>> import numpy as np
        >>> from dualarm import DualArmSystem
        >>> system = DualArmSystem.paper()
        >>> query = system.distance_query()
        >>> r = query.run(np.zeros(7), np.zeros(7))
        >>> r is query.result and bool(r.clearance == system.min_distance(
        ...     np.zeros(7), np.zeros(7)).clearance)
        True
        """
        return DistanceQuery(self, check_limits=check_limits, skip_checks=skip_checks)

    def _raise_status(self, outi: np.ndarray, shape: tuple[int, ...]) -> None:
        k = int(np.flatnonzero(outi[:, 2])[0])
        index = tuple(int(i) for i in np.unravel_index(k, shape))
        where = f" at index {index}" if shape else ""
        code, joint = int(outi[k, 2]), int(outi[k, 3])
        if code == KP.STATUS_LEFT_NONFINITE:
            raise ValueError(f"`q_left` contains NaN or inf{where}")
        if code == KP.STATUS_RIGHT_NONFINITE:
            raise ValueError(f"`q_right` contains NaN or inf{where}")
        arm = self._left if code == KP.STATUS_LEFT_LIMIT else self._right
        unit = "m" if arm.joint_types[joint - 1] == "prismatic" else "rad"
        raise ValueError(
            f"{arm.name} arm joint {joint} is outside its limits "
            f"[{arm.lower[joint - 1]:.6g}, {arm.upper[joint - 1]:.6g}] {unit}{where} "
            "(pass check_limits=False to skip this check)")

    def to_dict(self) -> dict:
        """Plain description (SI units) of the system, as written by dualarm.config."""
        def mat(T):
            return [[float(v) for v in row] for row in T]
        radius = (float(self._radius) if np.ndim(self._radius) == 0
                  else mat(self._radius))
        out = {
            "radius": radius,
            "threshold": float(self._threshold),
            "pairs": self._pairs_spec if self._pairs_spec else [list(p) for p in self._pairs],
            "base_left": mat(self._base_left),
            "base_right": mat(self._base_right),
            "left": self._left.to_dict(),
            "right": self._right.to_dict(),
        }
        if self._links is not None:
            out["model"] = "per-link"
            out["refine_band"] = self._refine_band
            out["links"] = {"left": [c.to_dict() for c in self._links[0]],
                            "right": [c.to_dict() for c in self._links[1]]}
            if self._skip_pairs:
                out["skip_pairs"] = [list(p) for p in self._skip_pairs]
        return out


def warm_up() -> None:
    """Compile (or load from numba's cache) every JIT kernel for the argument types the
    public API passes. After
    ``python -c "from dualarm.distance.system import warm_up; warm_up()"``
    has run once (the cache lives in the package's __pycache__, or NUMBA_CACHE_DIR), the
    first batch call of a process loads compiled code instead of compiling. (The first
    ``dualarm distance`` needs none of it when the ahead-of-time module is built:
    dualarm._aot.)
    """
    system = DualArmSystem.paper()
    q = np.zeros(7)
    system.min_distance(q, q)
    system.min_distance(q[None], q[None])
    system.min_distance(q[None], q[None], method="sampled", m=2, n=2)
    qs = np.zeros((PARALLEL_MIN, 7))
    system.min_distance(qs, qs)
    system.key_points(q, q)
    # the per-link model's kernels (polytopes in moving frames): a small synthetic model
    links = tuple(LinkCapsule(link=f"link_{k}", frame=k, start=np.zeros(3),
                              end=np.array([0.0, 0.0, 0.1]), radius=0.05,
                              hull=np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0],
                                             [0.0, 0.05, 0.0], [0.0, 0.0, 0.1]]))
                  for k in range(8))
    linked = system.replace(links=(links, links), refine_band=0.05)
    linked.min_distance(q, q)
    linked.min_distance(q[None], q[None])
    linked.min_distance(qs, qs)
