"""Paths and small helpers shared by the tests."""

from __future__ import annotations

import contextlib
import os
import socket
import threading
from pathlib import Path

#: The repository root.
ROOT = Path(__file__).resolve().parents[1]
#: Small data shipped with the tests.
DATA = ROOT / "tests" / "data"


def _shared_data() -> Path:
    """``../shared/data`` beside the repository; for a git worktree, beside the main
    checkout whose ``.git`` it points to; ``DUALARM_SHARED_DATA`` overrides both."""
    if os.environ.get("DUALARM_SHARED_DATA"):
        return Path(os.environ["DUALARM_SHARED_DATA"])
    here = ROOT.parent / "shared" / "data"
    git = ROOT / ".git"
    if not here.exists() and git.is_file():  # "gitdir: <main>/.git/worktrees/<name>"
        text = git.read_text(encoding="utf-8", errors="replace").strip()
        if text.startswith("gitdir:"):
            main = Path(text[len("gitdir:"):].strip()).parents[2]
            return main.parent / "shared" / "data"
    return here


#: Third-party reference data beside the repository (absent in a user's clone).
SHARED_DATA = _shared_data()


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def box_links(arm, *, hulls: str = "all", seed: int = 0):
    """A per-link model of ``arm`` for tests: in every chain frame 0..n one link, a box
    (its 8 corners are the link's polytope) with the capsule along its longest side that
    contains it exactly (radius = largest corner distance + 1e-6 m). hulls: "all",
    "fixed" (frame 0 only) or "none". Returns a tuple of LinkCapsule."""
    import numpy as np

    from dualarm.model.links import LinkCapsule

    rng = np.random.default_rng(seed)
    out = []
    for f in range(arm.n_joints + 1):
        half = rng.uniform([0.03, 0.03, 0.05], [0.06, 0.06, 0.12])
        centre = rng.uniform(-0.02, 0.02, 3) + np.array([0.0, 0.0, half[2]])
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        box = centre + corners * half
        a = centre - np.array([0.0, 0.0, half[2] - half[:2].max()])
        b = centre + np.array([0.0, 0.0, half[2] - half[:2].max()])
        ab = b - a
        t = np.clip((box - a) @ ab / (ab @ ab), 0.0, 1.0)
        r = float(np.linalg.norm(box - a - t[:, None] * ab, axis=1).max()) + 1e-6
        hull = box if (hulls == "all" or (hulls == "fixed" and f == 0)) else None
        out.append(LinkCapsule(link=f"box_{f}", frame=f, start=a, end=b, radius=r,
                               hull=hull, hull_slack=1e-6 if hull is not None else 0.0,
                               segment=min(3, f // 2)))
    return tuple(out)


@contextlib.contextmanager
def server_in_thread(system, **kw):
    """A :class:`dualarm.service.MonitorServer` of ``system`` (keyword arguments as its
    constructor's) serving in a daemon thread; stopped, joined and closed on exit."""
    from dualarm.service import MonitorServer

    srv = MonitorServer(system, **kw)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    try:
        yield srv
    finally:
        srv.stop()
        th.join(30)
        srv.close()


def coal_convex(points):
    """coal's convex shape of the convex hull of ``points`` (V, 3), m (an exact reference
    for distances between convex polytopes)."""
    import coal
    import numpy as np
    from scipy.spatial import ConvexHull

    h = ConvexHull(points)
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(h.simplices), len(points))
    m.addVertices(np.ascontiguousarray(points))
    m.addTriangles(np.ascontiguousarray(h.simplices, dtype=np.int64))
    m.endModel()
    m.buildConvexHull(False, "Qt")
    return m.convex
