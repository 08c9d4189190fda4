"""The simulation's log of a per-link system names the closest links the monitor judged."""

from __future__ import annotations

import numpy as np

from dualarm.geometry.presets import preset
from dualarm.logs import LINK_PAIR, LOG_COLUMNS, link_pair_names, read_log
from dualarm.sim.run import simulate


def test_simulation_log_of_a_per_link_system_has_the_links(tmp_path):
    system = preset("iiwa7-links").system
    path = tmp_path / "links.csv"
    res = simulate(system, "II", duration=0.3, progress=False, log_path=path)
    log = read_log(path)
    assert log.present == (*LOG_COLUMNS, LINK_PAIR)
    assert list(log.link_pair) == list(res.log.link_pair)
    ok = log.fault == ""
    assert ok.all()
    ref = system.min_distance(res.log.q_left, res.log.q_right, check_limits=False)
    assert list(log.link_pair) == list(link_pair_names(system, ref.elements))
    np.testing.assert_array_equal(log.pair, ref.pair)
