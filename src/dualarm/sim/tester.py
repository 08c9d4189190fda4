"""The simulated tester: a hand on each end effector, a spring-damper on a scripted path.

The hand's anchor ``a(t)`` (m, O_base) follows the motion's path; the hand pulls the end
effector E with

    F = k_hand (a - x) + c_hand (a_dot - x_dot),   |F| <= f_max

(N, applied at E through ``qfrc_applied``). ``k_hand`` = 500 N/m and ``c_hand`` = 30 N s/m
model a person's arm holding the handle; ``f_max`` = 60 N is the most the tester pushes
with (the seed reports resultant forces of 14-32 N): a person does not push harder when the
robot resists, the hand slips along instead. |F| is the resultant end-effector force that
is logged (``force_left``, ``force_right``) and that the seed plots (figs. 15, 18, 21).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["HandParams", "TesterHand"]


@dataclass(frozen=True)
class HandParams:
    """The tester's hand (SI units).

    Attributes
    ----------
    stiffness : float, N/m
    damping : float, N s/m
    f_max : float, N
        Largest force the tester exerts (``inf``: unbounded).
    """

    stiffness: float = 500.0
    damping: float = 30.0
    f_max: float = 60.0

    def __post_init__(self) -> None:
        for name in ("stiffness", "damping", "f_max"):
            v = getattr(self, name)
            if not (v >= 0) or (name != "f_max" and not math.isfinite(v)):
                raise ValueError(f"Expected hand `{name}` to be >= 0 (and finite), got {v!r}")


class TesterHand:
    """The hand on one arm's end effector.

    Parameters
    ----------
    model : mujoco.MjModel
    side : "left" or "right"
        Uses the site ``{side}_E``, the body it is in and the mocap body ``{side}_hand``.
    params : HandParams, optional
    """

    def __init__(self, model, side: str, params: HandParams | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.model = model
        self.params = params or HandParams()
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{side}_E")
        self.body = int(model.site_bodyid[self.site])
        hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_hand")
        self.mocap = int(model.body_mocapid[hand])
        self._jacp = np.zeros((3, model.nv))
        self.force = np.zeros(3)

    def apply(self, data, anchor: np.ndarray, anchor_vel: np.ndarray) -> float:
        """Add the hand force at E to ``data.qfrc_applied``; returns |F| (N).

        anchor, anchor_vel : shape (3,), m and m/s, O_base. Call after ``qfrc_applied`` was
        cleared for this tick.
        """
        mj = self._mj
        p = self.params
        x = data.site_xpos[self.site]
        mj.mj_jacSite(self.model, data, self._jacp, None, self.site)
        xdot = self._jacp @ data.qvel
        F = p.stiffness * (anchor - x) + p.damping * (anchor_vel - xdot)
        mag = float(np.linalg.norm(F))
        if mag > p.f_max:
            F *= p.f_max / mag
            mag = p.f_max
        self.force = F
        data.qfrc_applied += self._jacp.T @ F
        data.mocap_pos[self.mocap] = anchor
        return mag
