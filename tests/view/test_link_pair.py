"""The view names the closest links of a per-link system's log (``link_pair``) beside the
key segments, and a key-segment log as before."""

from __future__ import annotations

import dataclasses

import numpy as np

from dualarm.analysis.replay import replay
from dualarm.distance.system import DualArmSystem
from dualarm.geometry.presets import preset
from dualarm.logs import read_log, write_log
from dualarm.view.frames import LogFrames
from dualarm.view.page import ViewPage
from tests.support import DATA

LINKS = preset("iiwa7-links").system


def test_frames_of_a_per_link_log_name_the_links(tmp_path):
    joints = read_log(DATA / "replay_small.csv")
    full = replay(joints, LINKS)
    write_log(tmp_path / "links.csv", full, system=LINKS)
    back = read_log(tmp_path / "links.csv")
    for log in (full, back, joints):   # a joint log is replayed by the frames themselves
        frames = LogFrames(log, LINKS)
        k = int(np.argmin(frames.series("dc")))
        fr = frames.frame(k)
        assert fr.link_pair.startswith("lbr_link_") and fr.link_pair.endswith("'")
        r = int(frames.rows[k])
        assert fr.link_pair == frames.log.link_pair[r]
        text = ViewPage._details_md(fr)
        assert f"closest pair: {fr.link_pair} (key segments {fr.pair_name})" in text


def test_frames_of_a_key_segment_log_name_the_key_segments():
    frames = LogFrames(read_log(DATA / "replay_small.csv"), DualArmSystem.paper())
    fr = frames.frame(len(frames) // 2)
    assert fr.link_pair == "" and fr.pair_name
    assert f"closest pair: {fr.pair_name}  \n" in ViewPage._details_md(fr)


def test_frames_name_the_handles_where_they_meet_head_on():
    """Two rows at the tick where the handles meet head-on (tests/geometry/test_handle.py):
    the view names the handle pair."""
    from dualarm.logs import Log
    from tests.geometry.test_handle import Q_HEAD_ON

    log = Log.empty(2)
    log.t = np.array([0.0, 0.001])
    log.q_left = np.tile(Q_HEAD_ON, (2, 1))
    log.q_right = -log.q_left
    frames = LogFrames(replay(log, LINKS), LINKS)
    fr = frames.frame(0)
    assert fr.link_pair == "handle-handle'" and fr.pair_name == "DE-D'E'"
    assert "closest pair: handle-handle' (key segments DE-D'E')" in ViewPage._details_md(fr)


def test_a_per_link_page_draws_the_links_capsules():
    """A per-link system's page draws the capsules the monitor judges with (one per link,
    the handle included), posed by the frame's joint angles: every vertex of an arm's mesh
    is in or on one of its link capsules, and every capsule has vertices on its surface."""
    from dualarm.geometry.fit import point_segment_distance

    frames = LogFrames(read_log(DATA / "replay_small.csv"), LINKS)
    fr = frames.frame(frames.index_at(12.75))
    page = ViewPage(LINKS, host="127.0.0.1", port=0, title="t")
    try:
        page.draw(fr)
        for side, arm, base, q, caps in (
                ("left", LINKS.left, LINKS.base_left, fr.q_left, LINKS.links[0]),
                ("right", LINKS.right, LINKS.base_right, fr.q_right, LINKS.links[1])):
            mesh = page._arms[side]["capsules"]
            assert mesh.visible
            v = np.asarray(mesh.vertices, dtype=np.float64)
            F = base @ arm.frames(q)
            a = np.array([F[c.frame, :3, :3] @ c.start + F[c.frame, :3, 3] for c in caps])
            b = np.array([F[c.frame, :3, :3] @ c.end + F[c.frame, :3, 3] for c in caps])
            r = np.array([c.radius for c in caps])
            d = point_segment_distance(v[:, None], a[None], b[None])   # (V, links)
            assert (d <= r[None] + 1e-5).any(axis=1).all()   # each vertex in or on a capsule
            assert (np.isclose(d, r[None], atol=1e-5)).any(axis=0).all()   # each drawn
            assert any(c.link == "handle" for c in caps)
        page.draw(dataclasses.replace(fr, q_left=None))   # angles unknown: not drawn
        assert not page._arms["left"]["capsules"].visible
    finally:
        page.close()
