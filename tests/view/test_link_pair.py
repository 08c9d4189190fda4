"""The view names the closest links of a per-link system's log (``link_pair``) beside the
key segments, and a key-segment log as before."""

from __future__ import annotations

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
