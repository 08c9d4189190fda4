"""The monitor on a per-link system (tests.support.box_links): it names the closest pair in
key segments (``pair``, what logs and the wire carry) and in links (``elements``), its
closing speed is the rate of fall of dc, and step and run agree."""

from __future__ import annotations

import numpy as np

from dualarm.distance.system import DualArmSystem
from dualarm.monitor import CollisionMonitor, closing_speed
from tests.support import box_links


def _system():
    paper = DualArmSystem.paper()
    return paper.replace(links=(box_links(paper.left), box_links(paper.right, seed=1)),
                         refine_band=0.1)


def test_step_and_run_name_links_and_key_segments():
    system = _system()
    rng = np.random.default_rng(3)
    n = 120
    ql = rng.uniform(-1.0, 1.0, (n, 7))
    qr = rng.uniform(-1.0, 1.0, (n, 7))
    vl = rng.normal(size=(n, 7))
    vr = rng.normal(size=(n, 7))
    t = 0.01 * np.arange(n)
    trace = CollisionMonitor(system, "combined").run(t, ql, qr, qdot_left=vl, qdot_right=vr)
    mon = CollisionMonitor(system, "combined")
    seg_l, seg_r = system.element_segments
    for k in range(n):
        tick = mon.step(t[k], ql[k], qr[k], qdot_left=vl[k], qdot_right=vr[k])
        assert tick.elements == tuple(int(v) for v in trace.elements[k])
        assert tick.pair == (seg_l[tick.elements[0]], seg_r[tick.elements[1]])
        assert tick.pair == tuple(int(v) for v in trace.pair[k])
        assert tick.clearance == trace.clearance[k] and tick.state == trace.state_names[k]
    assert (trace.elements != trace.pair).any()  # links, not key segments
    assert trace.pair.max() <= 3


def test_closing_speed_is_the_fall_of_dc():
    system = _system()
    rng = np.random.default_rng(4)
    ql = rng.uniform(-1.0, 1.0, (200, 7))
    qr = rng.uniform(-1.0, 1.0, (200, 7))
    vl = rng.normal(size=(200, 7))
    vr = rng.normal(size=(200, 7))
    res = system.min_distance(ql, qr)
    vc = closing_speed(system, ql, qr, vl, vr, res.elements, res.left_point, res.right_point)
    dt = 1e-6
    after = system.min_distance(ql + dt * vl, qr + dt * vr)
    stay = (after.elements == res.elements).all(axis=1) & (res.clearance > 0.01)
    fall = -(after.clearance - res.clearance) / dt
    assert stay.sum() > 100
    assert np.median(np.abs(vc - fall)[stay]) < 1e-4
    one = closing_speed(system, ql[0], qr[0], vl[0], vr[0], res.elements[0],
                        res.left_point[0], res.right_point[0])
    assert one == vc[0]
    # an unknown pair or a non-finite velocity: NaN
    assert np.isnan(closing_speed(system, ql[0], qr[0], vl[0] * np.nan, vr[0],
                                  res.elements[0], res.left_point[0], res.right_point[0]))
