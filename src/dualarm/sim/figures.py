"""Figures of a simulated run that the paper would have wanted (needs matplotlib).

- :func:`force_vs_clearance`: the pushing hands' force against dc. The slope of |F| over
  the fall of dc is the stiffness the tester feels: about 0.1 N/mm at K = 100 N/m, about
  3 N/mm once the monitor has switched to 3000 N/m; the kink at df is the switch.
- :func:`top_view`: the key-point model seen from above (x right, y forward, O_base) at the
  start and at the closest approach, with the trajectory of the closest pair's witness
  points over the run.
- :func:`force_curves`: left and right hand forces over time, drawn so that both stay
  visible where they coincide (left: thick solid, right: thin dashed on top).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dualarm._figures import LEFT_COLOR, RIGHT_COLOR, new_figure, save_png

__all__ = ["force_curves", "force_vs_clearance", "top_view", "write_run_figures"]


def _figure(figsize):
    """A new figure and its one axes."""
    fig = new_figure(figsize=figsize)
    return fig, fig.add_subplot()


def _save(fig, path) -> Path:
    """Lay out and write (110 dpi) one figure; the path written."""
    fig.tight_layout()
    return save_png(fig, path, dpi=110)


def force_vs_clearance(log, path, *, threshold: float, title: str = "") -> Path:
    """|F| of each hand (N) against dc (mm, decreasing to the right), coloured by state."""
    fig, ax = _figure((6.4, 4.2))
    dc = np.asarray(log.dc) * 1e3
    st = np.asarray(log.state, dtype=object)
    # the approach only: up to the closest approach
    k = int(np.nanargmin(log.dc)) + 1
    for f, lab, ls, lw, color in ((log.force_left, "left hand", "-", 2.4, LEFT_COLOR),
                                  (log.force_right, "right hand", "--", 1.2, RIGHT_COLOR)):
        ax.plot(dc[:k], np.asarray(f)[:k], ls, lw=lw, color=color, label=lab)
    det = (st[:k] == "detected") | (st[:k] == "stop")
    if det.any():
        ax.scatter(dc[:k][det], np.asarray(log.force_left)[:k][det], s=4, c="red",
                   label="detected / stop (left)", zorder=3)
    ax.axvline(threshold * 1e3, color="k", lw=0.8, ls=":", label=f"df = {threshold * 1e3:.0f} mm")
    ax.invert_xaxis()
    ax.set_xlabel("dc (mm), approach from left to right")
    ax.set_ylabel("|F| of the hand (N)")
    ax.set_title(title or "force against dc", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def top_view(log, system, path, *, title: str = "") -> Path:
    """x-y view of both arms' key points at the start and at the closest approach, and the
    closest pair's witness points along the run."""
    kl, kr = system.key_points(log.q_left, log.q_right, check_limits=False)
    res = system.min_distance(log.q_left, log.q_right, check_limits=False)
    wl = np.asarray(res.left_point)
    wr = np.asarray(res.right_point)
    k = int(np.nanargmin(log.dc))
    fig, ax = _figure((5.6, 5.6))
    for idx, alpha, lab in ((0, 0.35, "start"), (k, 1.0, f"closest, t = {log.t[k]:.2f} s")):
        for pts, c in ((kl[idx], LEFT_COLOR), (kr[idx], RIGHT_COLOR)):
            ax.plot(pts[:, 0], pts[:, 1], "o-", color=c, alpha=alpha, lw=2)
        ax.plot([], [], "o-", color="gray", alpha=alpha, label=lab)
    ax.plot(wl[:, 0], wl[:, 1], color=LEFT_COLOR, lw=0.8, ls=":", label="left witness path")
    ax.plot(wr[:, 0], wr[:, 1], color=RIGHT_COLOR, lw=0.8, ls=":", label="right witness path")
    ax.plot([wl[k, 0], wr[k, 0]], [wl[k, 1], wr[k, 1]], "r-", lw=1.5,
            label=f"closest pair, dc = {log.dc[k]:.3f} m")
    for base, c, side in ((system.base_left, LEFT_COLOR, "left"),
                          (system.base_right, RIGHT_COLOR, "right")):
        ax.plot(base[0, 3], base[1, 3], "s", color=c, ms=8, label=f"{side} base")
    ax.plot(0, 0, "k+", ms=10, label="O_base origin")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m), O_base")
    ax.set_ylabel("y (m), forward")
    ax.set_title(title or "top view", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def force_curves(log, path, *, title: str = "") -> Path:
    """|F| of both hands over time: left thick solid, right thin dashed (both visible)."""
    fig, ax = _figure((6.4, 3.6))
    ax.plot(log.t, log.force_left, "-", lw=3.0, color=LEFT_COLOR, label="left hand")
    ax.plot(log.t, log.force_right, "--", lw=1.2, color=RIGHT_COLOR, label="right hand")
    st = np.asarray(log.state, dtype=object)
    det = (st == "detected") | (st == "stop")
    if det.any():
        ax.fill_between(log.t, 0, 1, where=det, transform=ax.get_xaxis_transform(),
                        color="red", alpha=0.08, label="detected / stop")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|F| (N)")
    ax.set_title(title or "hand forces", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def write_run_figures(log, system, out, *, prefix: str = "", title: str = "") -> list[Path]:
    """All three figures into directory ``out``: ``<prefix>force_vs_dc.png``,
    ``<prefix>top_view.png``, ``<prefix>forces.png``."""
    out = Path(out)
    return [force_vs_clearance(log, out / f"{prefix}force_vs_dc.png",
                               threshold=system.threshold, title=title),
            top_view(log, system, out / f"{prefix}top_view.png", title=title),
            force_curves(log, out / f"{prefix}forces.png", title=title)]
