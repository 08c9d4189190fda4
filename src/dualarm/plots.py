"""Figures of a log, as in section 4 of the paper (figs. 13-15), as PNG files.

``write_figures`` writes three files into a directory (with an optional name prefix):

``<prefix>model3d.png``
    The key point model A..E of both arms in O_base at a few instants: the start, the
    first detection, the closest approach (smallest dc) and the end, one 3D panel each,
    with the closest pair's witness points joined by a dashed line (fig. 13).
``<prefix>distance.png``
    The clearance dc over time with df as a horizontal line, the detected (dc < df) and
    fault intervals shaded, and the commanded stiffness on a second axis (fig. 14).
``<prefix>force.png``
    The resultant end-effector force of both arms over time (fig. 15). A replayed real log
    has no forces: then the commanded stiffness is drawn instead and the title says so.

matplotlib (the ``plot`` extra) is imported only when a figure is drawn, through its
object-oriented API and the Agg canvas: no pyplot state, no change of the user's backend.
Long logs are reduced to a min/max envelope of a few thousand points per curve, so a
10^6-row log plots in about a second without losing peaks.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dualarm._figures import LEFT_COLOR, RIGHT_COLOR, new_figure, save_png, ticks
from dualarm._optional import require
from dualarm.distance.system import DualArmSystem
from dualarm.logs import Log, read_log

__all__ = ["FIGURE_NAMES", "FigureData", "plot_log_file", "write_figures"]

#: The file names written by :func:`write_figures` (after the prefix).
FIGURE_NAMES: tuple[str, ...] = ("model3d.png", "distance.png", "force.png")

DPI = 120
_DETECT_COLOR = "#f4a259"
_FAULT_COLOR = "#c0392b"
_MAX_POINTS = 4000        # envelope buckets per curve for long logs


def _mpl():
    """:func:`dualarm._figures.new_figure`, with the 3d projection registered, or a
    one-line ImportError that says what to install."""
    require("mpl_toolkits.mplot3d", extra="plot", what="figures",  # the 3d projection
            package="matplotlib", plural=True)
    return new_figure


# ------------------------------------------------------------------------------ helpers
def _envelope(t: np.ndarray, y: np.ndarray, max_points: int = _MAX_POINTS
              ) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a long curve to the min and max of each of ``max_points // 2`` buckets, in
    time order, so peaks survive. NaN stays NaN (a gap). Shapes (n,) -> (m,)."""
    n = t.shape[0]
    if n <= max_points:
        return t, y
    nb = max_points // 2
    bs = -(-n // nb)  # bucket size
    nb = -(-n // bs)
    pad = nb * bs - n
    yp = np.concatenate([y, np.full(pad, np.nan)]).reshape(nb, bs)
    tp = np.concatenate([t, np.full(pad, t[-1])])
    ok = np.isfinite(yp)
    i_min = np.argmin(np.where(ok, yp, np.inf), axis=1)
    i_max = np.argmax(np.where(ok, yp, -np.inf), axis=1)
    base = np.arange(nb) * bs
    first = base + np.minimum(i_min, i_max)
    second = base + np.maximum(i_min, i_max)
    idx = np.stack([first, second], axis=1).ravel()
    yy = yp.ravel()[idx]
    yy[np.repeat(~ok.any(axis=1), 2)] = np.nan
    return tp[idx], yy


def _spans(t: np.ndarray, mask: np.ndarray, min_width: float) -> list[tuple[float, float]]:
    """Intervals [start, width) of the runs of True in mask over time t (n,); each run
    lasts until the next sample and is at least ``min_width`` wide; runs closer than
    ``min_width`` are merged so a noisy log gives a bounded number of patches."""
    if not mask.any():
        return []
    m = mask.astype(np.int8)
    d = np.diff(np.concatenate([[0], m, [0]]))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)  # exclusive
    t_end = np.concatenate([t[1:], [t[-1] + (t[-1] - t[-2] if t.size > 1 else min_width)]])
    out: list[list[float]] = []
    for s, e in zip(t[starts], t_end[stops - 1], strict=True):
        if out and s - out[-1][1] < min_width:
            out[-1][1] = max(out[-1][1], e)
        else:
            out.append([s, e])
    return [(s, max(e - s, min_width)) for s, e in out]


def _finite_time(log: Log) -> tuple[np.ndarray, np.ndarray]:
    """Rows with a finite time, and their times."""
    idx = np.flatnonzero(np.isfinite(log.t))
    return idx, log.t[idx]


def _key_points_full(log: Log, system: DualArmSystem | None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Key points A..E of both arms, (n, 5, 3) m each; A from the base transform and the
    arm's key point A when a system is given (NaN otherwise). Key points missing from the
    log but computable from finite joint angles (system given) are computed. (Called with
    the few picked rows.)"""
    n = len(log)
    out = []
    for side in ("left", "right"):
        kp = np.full((n, 5, 3), np.nan)
        kp[:, 1:] = getattr(log, f"key_{side}")
        if system is not None:
            arm = system.left if side == "left" else system.right
            q = getattr(log, f"q_{side}")
            need = ~np.isfinite(kp[:, 1:]).all(axis=(1, 2)) & np.isfinite(q).all(axis=1)
            if arm.key_frames[0] == 0:  # A fixed in the arm's base: no angles needed
                base = system.base_left if side == "left" else system.base_right
                kp[:, 0] = base[:3, :3] @ arm.key_offsets[0] + base[:3, 3]
            else:  # A moves with the arm (key_links): computed from the angles
                need |= np.isfinite(q).all(axis=1)
            if need.any():
                kp[need] = system.kernel.key_points(side, q[need])
        out.append(kp)
    return out[0], out[1]


def _judged_dc(log: Log, rows=slice(None)) -> np.ndarray:
    """dc of the rows, NaN for fault rows (their dc comes from angles that could not be
    judged, e.g. out of limits: not drawn, not a minimum)."""
    return np.where(log.state[rows] == "fault", np.nan, log.dc[rows])


def _instants(log: Log) -> list[tuple[str, int]]:
    """(label, row) of start, first detection, closest approach and end (distinct rows)."""
    idx, _ = _finite_time(log)
    if idx.size == 0:
        idx = np.arange(len(log))
    picks = [("start", int(idx[0]))]
    det = np.flatnonzero(log.state[idx] == "detected")
    if det.size:
        picks.append(("first detection", int(idx[det[0]])))
    dc = _judged_dc(log, idx)
    if np.isfinite(dc).any():
        picks.append(("closest approach", int(idx[np.nanargmin(dc)])))
    picks.append(("end", int(idx[-1])))
    seen: dict[int, str] = {}
    for label, row in picks:
        seen[row] = f"{seen[row]} = {label}" if row in seen else label
    return sorted(((lab, row) for row, lab in seen.items()), key=lambda p: p[1])


def _threshold(system: DualArmSystem | None) -> tuple[float, str]:
    if system is not None:
        return float(system.threshold), ""
    from dualarm.model.paper import PAPER_THRESHOLD

    return float(PAPER_THRESHOLD), " (paper preset)"


def _shade(ax, t: np.ndarray, log_rows: np.ndarray, log: Log, df: float | None = None
           ) -> None:
    """Shade detected and fault intervals on ax (full height): the log's own states. When
    the df drawn (``df``) is not the one the log's rows were judged with (its ``threshold``
    column), the label says the states are the recorded ones, with their df."""
    if t.size == 0:
        return
    rng = float(t[-1] - t[0]) if t.size > 1 else 1.0
    min_w = max(rng / 1500.0, 1e-9)
    state = log.state[log_rows]
    tr = ax.get_xaxis_transform()
    detected = "detected (dc < df)"
    if df is not None and log.threshold is not None:
        judged = np.asarray(log.threshold, dtype=np.float64)[log_rows]
        judged = judged[np.isfinite(judged)]
        if judged.size and not np.allclose(judged, df, rtol=0.0, atol=5e-7):
            lo, hi = float(judged.min()), float(judged.max())
            at = f"{lo:.3f} m" if hi - lo < 5e-4 else f"{lo:.3f}–{hi:.3f} m"
            detected = f"detected as recorded (dc < the log's df, {at})"
    for mask, color, alpha, label in (
            (state == "detected", _DETECT_COLOR, 0.30, detected),
            (state == "fault", _FAULT_COLOR, 0.35, "fault (stiff)")):
        mask = np.asarray(mask, dtype=bool)
        spans = _spans(t, mask, min_w)
        if spans:
            n_rows = int(np.count_nonzero(mask))
            runs = int(np.count_nonzero(np.diff(mask.astype(np.int8), prepend=0) == 1))
            ax.broken_barh(spans, (0, 1), transform=tr, facecolor=color, alpha=alpha,
                           edgecolor="none", zorder=0,
                           label=f"{label}: {runs} interval{'s' * (runs != 1)}, {n_rows} rows")


def _xlim(ax, t: np.ndarray) -> None:
    if t.size > 1 and t[-1] > t[0]:
        ax.set_xlim(float(t[0]), float(t[-1]))


def _suptitle(title: str, what: str) -> str:
    return f"{title} — {what}" if title else what


# ------------------------------------------------------------------------------ figures
def _fig_model3d(Figure, log: Log, system: DualArmSystem | None, title: str,
                 snapshot=None):
    picks = _instants(log)
    rows = [r for _, r in picks]
    snap = log.take(rows) if snapshot is None else snapshot(rows)
    kl, kr = _key_points_full(snap, system)
    ncols = 2 if len(picks) > 1 else 1
    nrows = (len(picks) + 1) // 2
    fig = Figure(figsize=(11, 5.2 * nrows), dpi=DPI, layout="constrained")
    pts = np.concatenate([kl.reshape(-1, 3), kr.reshape(-1, 3)])
    pts = pts[np.isfinite(pts).all(axis=1)]
    if pts.size:
        center = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        half = 0.5 * float(np.max(pts.max(axis=0) - pts.min(axis=0))) * 1.1 + 0.05
    else:
        center, half = np.zeros(3), 1.0
    a_note = "" if system is not None else " (A, A' unknown without a system: not drawn)"
    for k, (label, _) in enumerate(picks):
        r = k  # row of the snapshot
        ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
        for kp, color, names, side in ((kl[r], LEFT_COLOR, "ABCDE", "left"),
                                       (kr[r], RIGHT_COLOR, ["A'", "B'", "C'", "D'", "E'"],
                                        "right")):
            ok = np.isfinite(kp).all(axis=1)
            ax.plot(kp[:, 0], kp[:, 1], kp[:, 2], "-o", color=color, lw=3, ms=5,
                    label=f"{side} arm")
            for name, p, good in zip(names, kp, ok, strict=True):
                if good:
                    ax.text(p[0], p[1], p[2], f" {name}", color=color, fontsize=8)
        i, j = (int(v) for v in snap.pair[r])
        dc = snap.dc[r] if snap.state[r] != "fault" else np.nan
        if i >= 0 and j >= 0:
            from dualarm import _aot  # the compiled segment distance, without numba

            p0, p1, q0, q1 = kl[r, i], kl[r, i + 1], kr[r, j], kr[r, j + 1]
            if np.isfinite([p0, p1, q0, q1]).all():
                _, s, u = _aot.kernels().segment_pair(*(float(v) for v in (*p0, *p1, *q0,
                                                                            *q1)))
                wl = p0 + float(s) * (p1 - p0)
                wr = q0 + float(u) * (q1 - q0)
                ax.plot(*np.stack([wl, wr]).T, "--", color="k", lw=1.2,
                        label="closest pair (witness points)")
        state = snap.state[r] or "—"
        dc_txt = f"dc = {dc:.4f} m" if np.isfinite(dc) else "dc unknown"
        ax.set_title(f"{label}\nt = {snap.t[r]:.3f} s, {dc_txt}, {state}", fontsize=10)
        ax.set_xlim(center[0] - half, center[0] + half)
        ax.set_ylim(center[1] - half, center[1] + half)
        ax.set_zlim(center[2] - half, center[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.tick_params(labelsize=7)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # each label is laid out twice a save
            axis.set_major_locator(ticks(most=4))
        if k == 0:
            ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(_suptitle(title, "key point model in O_base" + a_note), fontsize=12)
    return fig


def _fig_distance(Figure, log: Log, system: DualArmSystem | None, title: str):
    fig = Figure(figsize=(10, 5.2), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    rows, t = _finite_time(log)
    df, df_note = _threshold(system)
    _shade(ax, t, rows, log, df)
    dc = _judged_dc(log, rows)
    tt, yy = _envelope(t, dc)
    per_link = system is not None and system.model == "per-link"
    what = ("dc, the links' clearance" if per_link else "dc = d − r_i − r_j")
    ax.plot(tt, yy, color="k", lw=1.4, label=f"{what} (not drawn for fault rows)", zorder=3)
    ax.axhline(df, color=_FAULT_COLOR, ls="--", lw=1.4, label=f"df = {df:.3f} m{df_note}",
               zorder=2)
    if np.isfinite(dc).any():
        k = int(np.nanargmin(dc))
        ties = np.flatnonzero(dc == dc[k])   # e.g. a log's 1 um resolution: a plateau
        at = (f"at t = {t[k]:.3f} s" if ties.size == 1 else
              f"at t = {t[ties[0]]:.3f} .. {t[ties[-1]]:.3f} s ({ties.size} rows)")
        ax.plot(t[k], dc[k], "v", color="k", ms=8, zorder=4,
                label=f"min dc = {dc[k]:.3f} m {at}")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("minimum distance dc (m)")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    st = np.concatenate([log.stiffness_left[rows], log.stiffness_right[rows]])
    if np.isfinite(st).any():
        ax2 = ax.twinx()
        for side, ls in (("left", "-"), ("right", ":")):
            ts, ks = _envelope(t, getattr(log, f"stiffness_{side}")[rows])
            ax2.plot(ts, ks, ls, color="#7f7f7f", lw=1.0, drawstyle="steps-post",
                     label=f"stiffness {side} (N/m)")
        ax2.set_ylabel("commanded stiffness K (N/m)", color="#555555")
        ax2.set_ylim(0, max(float(np.nanmax(st)) * 1.15, 1.0))
        h2, l2 = ax2.get_legend_handles_labels()
        handles += h2
        labels += l2
    _xlim(ax, t)
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=8)
    fig.suptitle(_suptitle(title, "minimum distance between the arms"), fontsize=12)
    return fig


def _fig_force(Figure, log: Log, system: DualArmSystem | None, title: str):
    fig = Figure(figsize=(10, 5.2), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    rows, t = _finite_time(log)
    _shade(ax, t, rows, log)
    has_force = bool(np.isfinite(log.force_left[rows]).any()
                     or np.isfinite(log.force_right[rows]).any())
    if has_force:
        for side, color in (("left", LEFT_COLOR), ("right", RIGHT_COLOR)):
            f = getattr(log, f"force_{side}")[rows]
            tt, yy = _envelope(t, f)
            peak = (f" (max {np.nanmax(f):.1f} N)" if np.isfinite(f).any() else "")
            ax.plot(tt, yy, color=color, lw=1.4, label=f"F {side}{peak}")
        ax.set_ylabel("resultant end-effector force F (N)")
        what = "resultant end-effector force"
    else:
        for side, color in (("left", LEFT_COLOR), ("right", RIGHT_COLOR)):
            tt, yy = _envelope(t, getattr(log, f"stiffness_{side}")[rows])
            ax.plot(tt, yy, color=color, lw=1.4, drawstyle="steps-post",
                    ls="-" if side == "left" else "--", label=f"K {side}")
        ax.set_ylabel("commanded stiffness K (N/m)")
        what = "no forces in this log: commanded Cartesian stiffness shown instead"
    ax.set_xlabel("time t (s)")
    ax.grid(alpha=0.3)
    _xlim(ax, t)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=3,
               fontsize=8)
    fig.suptitle(_suptitle(title, what), fontsize=12)
    return fig


def write_figures(log: Log, out_dir: str | os.PathLike, *, system: DualArmSystem | None = None,
                  title: str = "", prefix: str = "", snapshot=None) -> list[Path]:
    """Write the model, distance and force figures of a log as PNG files.

    Parameters
    ----------
    log : Log
        n >= 1 rows; uses t (s), key points (n, 4, 3) m (or q (n, 7) rad with a system),
        dc (m), pair, state, force_left/right (N), stiffness_left/right (N/m). Missing
        values (NaN, "") are left out.
    out_dir : directory, created if needed
    system : DualArmSystem, optional
        Gives df (else the paper preset's df), the base points A, A' and key points for
        rows that have joint angles but no key points.
    title : str
        Prefixed to each figure's title (e.g. "motion I").
    prefix : str
        Prefixed to each file name (e.g. "motion_I_").
    snapshot : callable, optional
        ``snapshot(rows) -> Log`` of those rows with key points or joint angles, for a
        ``log`` that holds only the curves (:class:`FigureData`); default ``log.take``.

    Returns
    -------
    list of Path
        ``out_dir/<prefix>model3d.png``, ``<prefix>distance.png``, ``<prefix>force.png``.

    Raises
    ------
    ValueError
        An empty log or a malformed one (see :meth:`Log.validate`), or a non-DualArmSystem.
    ImportError
        matplotlib is not installed (``pip install "dualarm[plot]"``).
    """
    if not isinstance(log, Log):
        raise ValueError(f"Expected `log` to be a Log, got {type(log).__name__}")
    log.validate()
    if len(log) == 0:
        raise ValueError("Expected `log` to have at least one row, got 0")
    if system is not None and not isinstance(system, DualArmSystem):
        raise ValueError(f"Expected `system` to be a DualArmSystem or None, got "
                         f"{type(system).__name__}")
    if any(sep in prefix for sep in ("/", "\\")):
        raise ValueError(f"Expected `prefix` to be a file name prefix, got {prefix!r}")
    Figure = _mpl()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in zip(FIGURE_NAMES, (_fig_model3d, _fig_distance, _fig_force),
                          strict=True):
        fig = (make(Figure, log, system, title, snapshot) if make is _fig_model3d
               else make(Figure, log, system, title))
        paths.append(save_png(fig, out / f"{prefix}{name}"))
    return paths


def plot_log_file(path: str | os.PathLike, out_dir: str | os.PathLike, *,
                  system: DualArmSystem | None = None, title: str = "",
                  prefix: str = "") -> list[Path]:
    """Read a full log (needs at least ``t`` and ``dc``) and write its figures.

    Raises LogFormatError for a malformed file (see :func:`dualarm.logs.read_log`).
    """
    log = read_log(path, required=("t", "dc"))
    return write_figures(log, out_dir, system=system, title=title or Path(path).stem,
                         prefix=prefix)


_STATE_WORDS = ("", "safe", "detected", "fault")


class FigureData:
    """What :func:`write_figures` needs of a long log, collected chunk by chunk.

    ``add(chunk)`` keeps, per row, t, dc, state, both stiffnesses and both forces (about
    56 bytes a row, against about 1 KB a row for a whole :class:`Log` in memory), and the
    full rows of the instants the 3D figure shows (start, first detection, closest
    approach of rows that are not faults, end; four rows). ``write(out_dir, ...)`` draws
    the same figures as ``write_figures`` of the whole log.
    """

    def __init__(self) -> None:
        self._cols: dict[str, list[np.ndarray]] = {k: [] for k in (
            "t", "dc", "state", "stiffness_left", "stiffness_right", "force_left",
            "force_right")}
        self.rows = 0
        self._snap: dict[str, tuple[int, Log]] = {}  # label -> (global row, 1-row Log)

    def add(self, log: Log) -> None:
        """Collect the rows of one chunk (after the previous one)."""
        n = len(log)
        if n == 0:
            return
        for k in ("t", "dc", "stiffness_left", "stiffness_right", "force_left",
                  "force_right"):
            self._cols[k].append(np.asarray(getattr(log, k), dtype=np.float64).copy())
        codes = np.zeros(n, dtype=np.int8)
        for c, w in enumerate(_STATE_WORDS[1:], start=1):
            codes[log.state == w] = c
        self._cols["state"].append(codes)
        idx, _ = _finite_time(log)
        base = self.rows
        if idx.size:
            if "start" not in self._snap:
                self._snap["start"] = (base + int(idx[0]), log.take([int(idx[0])]))
            self._snap["end"] = (base + int(idx[-1]), log.take([int(idx[-1])]))
            det = np.flatnonzero(log.state[idx] == "detected")
            if det.size and "first detection" not in self._snap:
                r = int(idx[det[0]])
                self._snap["first detection"] = (base + r, log.take([r]))
            dc = _judged_dc(log, idx)
            if np.isfinite(dc).any():
                r = int(idx[np.nanargmin(dc)])
                old = self._snap.get("closest approach")
                if old is None or not _judged_dc(log, [r])[0] >= _judged_dc(old[1])[0]:
                    self._snap["closest approach"] = (base + r, log.take([r]))
        self.rows += n

    def log(self) -> Log:
        """The collected curves as a Log (joint angles and key points absent: read-only
        NaN views that take no memory)."""
        n = self.rows
        cat = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in self._cols.items()}
        return Log(t=cat["t"], q_left=np.broadcast_to(np.nan, (n, 7)),
                  q_right=np.broadcast_to(np.nan, (n, 7)),
                  key_left=np.broadcast_to(np.nan, (n, 4, 3)),
                  key_right=np.broadcast_to(np.nan, (n, 4, 3)),
                  force_left=cat["force_left"], force_right=cat["force_right"],
                  d=np.broadcast_to(np.nan, (n,)), dc=cat["dc"],
                  pair=np.broadcast_to(np.int64(-1), (n, 2)),
                  state=np.asarray(_STATE_WORDS, dtype=object)[cat["state"].astype(np.intp)],
                  stiffness_left=cat["stiffness_left"], stiffness_right=cat["stiffness_right"],
                  fault=np.broadcast_to(np.array("", dtype=object), (n,)))

    def snapshot(self, rows: list[int]) -> Log:
        """The full rows ``rows`` (global indices of instants collected by ``add``)."""
        from dualarm.logs import concat_logs

        have = {r: lg for r, lg in self._snap.values()}
        return concat_logs([have[r] for r in rows])

    def write(self, out_dir: str | os.PathLike, *, system: DualArmSystem | None = None,
              title: str = "", prefix: str = "") -> list[Path]:
        """:func:`write_figures` of the collected log."""
        return write_figures(self.log(), out_dir, system=system, title=title, prefix=prefix,
                             snapshot=self.snapshot)
