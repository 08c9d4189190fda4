"""The protective stop's hold (CartesianImpedance.hold): it holds the joint angles of the
stop's onset, brakes a pushed arm instead of following it, and keeps the repulsion."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from dualarm import DualArmSystem  # noqa: E402
from dualarm.sim.controller import CartesianImpedance, ImpedanceGains  # noqa: E402
from dualarm.sim.model import build_model  # noqa: E402

SYSTEM = DualArmSystem.paper()
Q0 = np.array([0.3, 0.5, -0.2, -1.2, 0.1, 0.6, 0.0])


@pytest.fixture(scope="module")
def model():
    return build_model(SYSTEM)


def _start(model, qd0):
    data = mujoco.MjData(model)
    ctl = CartesianImpedance(model, "left")
    data.qpos[ctl.qadr] = Q0
    mujoco.mj_forward(model, data)
    ctl.reset(data)
    data.qvel[ctl.dof] = qd0
    mujoco.mj_forward(model, data)
    return data, ctl


def test_hold_is_a_pd_on_the_onset_angles_plus_the_extra_torque(model):
    """tau = clip(b + K_h (q_onset - q) - D_h qdot + tau_extra), the onset angles latched at
    the first call and kept (not moved along the velocity the arm had then)."""
    g = ImpedanceGains()
    rng = np.random.default_rng(5)
    qd0 = np.array([0.8, -0.5, 0.4, 0.6, -0.3, 0.2, 0.1])
    data, ctl = _start(model, qd0)
    ctl.torque(data, 3000.0, 1e-3)  # the impedance law before the stop
    extra = rng.normal(0, 2.0, 7)
    q_onset = data.qpos[ctl.qadr].copy()
    for _ in range(30):
        q = data.qpos[ctl.qadr].copy()
        qd = data.qvel[ctl.dof].copy()
        bias = data.qfrc_bias[ctl.dof].copy()
        tau = ctl.hold(data, extra)
        want = np.clip(bias + g.hold_stiffness * (q_onset - q) - g.hold_damping * qd + extra,
                       -ctl.tau_max, ctl.tau_max)
        np.testing.assert_allclose(tau, want, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(data.ctrl[ctl.act], tau)
        assert ctl.saturated == bool(np.any(np.abs(want) >= ctl.tau_max * (1 - 1e-9)))
        mujoco.mj_step(model, data)
    # the arm moved (it had a velocity), the reference did not
    assert np.abs(data.qpos[ctl.qadr] - q_onset).max() > 1e-3
    # after the impedance law runs again, the next stop latches anew
    ctl.torque(data, 3000.0, 1e-3)
    q_new = data.qpos[ctl.qadr].copy()
    bias = data.qfrc_bias[ctl.dof].copy()
    qd = data.qvel[ctl.dof].copy()
    tau = ctl.hold(data)
    np.testing.assert_allclose(tau, np.clip(bias - g.hold_damping * qd, -ctl.tau_max,
                                            ctl.tau_max), rtol=1e-12, atol=1e-9)
    assert np.abs(q_new - q_onset).max() > 1e-3


def test_hold_brakes_a_moving_arm_instead_of_following_it(model):
    """From 2 rad/s on joints 1, 2 and 4, the held arm stops within a fraction of the
    v^2 / (2 * 5 rad/s^2) = 0.4 rad that a braking reference starting from that velocity
    (the former hold) would have commanded, and then stands still."""
    qd0 = np.zeros(7)
    qd0[[0, 1, 3]] = 2.0
    data, ctl = _start(model, qd0)
    ctl.torque(data, 3000.0, 1e-3)
    q_onset = data.qpos[ctl.qadr].copy()
    excursion = []
    for _ in range(600):  # 0.6 s
        ctl.hold(data)
        mujoco.mj_step(model, data)
        excursion.append(np.abs(data.qpos[ctl.qadr] - q_onset).max())
    assert max(excursion) < 0.25 * 2.0 ** 2 / (2 * 5.0)
    assert np.abs(data.qvel[ctl.dof]).max() < 0.05
