"""MuJoCo reproduction of the paper's test (section 4).

Two arms under torque-level Cartesian impedance control, a simulated tester hand on each
end effector, scripted motions I, II, III, and the collision monitor commanding the
stiffness every 1 ms tick. Needs the ``sim`` extra (``pip install "dualarm[sim]"``).

- :mod:`dualarm.sim.model`: the MJCF model generated from a DualArmSystem
- :mod:`dualarm.sim.controller`: Cartesian impedance controller
- :mod:`dualarm.sim.tester`: the tester's hand (spring-damper on a scripted path)
- :mod:`dualarm.sim.motions`: motions I, II, III
- :mod:`dualarm.sim.run`: :func:`simulate`
"""

from __future__ import annotations

__all__ = ["MOTIONS", "SimResult", "simulate"]


def __getattr__(name: str):
    """Lazy re-exports, so that ``import dualarm.cli.sim`` stays cheap for the CLI."""
    if name in ("simulate", "SimResult"):
        from dualarm.sim import run

        return getattr(run, name)
    if name == "MOTIONS":
        from dualarm.sim.motions import MOTIONS

        return MOTIONS
    raise AttributeError(f"module 'dualarm.sim' has no attribute {name!r}")
