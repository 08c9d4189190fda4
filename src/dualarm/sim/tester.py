"""The simulated tester: a hand on each end effector, a spring-damper on a scripted path.

The hand's anchor ``a(t)`` (m, O_base) follows the motion's path; the hand pulls the end
effector E with

    F = k_hand (a - x) + c_hand (a_dot - x_dot),   |F| <= f_max

(N, applied at E through ``qfrc_applied``). ``k_hand`` = 500 N/m and ``c_hand`` = 30 N s/m
model a person's arm holding the handle; ``f_max`` is the most the tester pushes with: a
person does not push harder when the robot resists, the hand slips along instead. |F| is
the resultant end-effector force that is logged (``force_left``, ``force_right``) and that
the seed plots (figs. 15, 18, 21).

Two testers (both :class:`HandParams`):

``HandParams()`` (the default of :func:`dualarm.sim.run.simulate`)
    The scripted hand: f_max = 60 N, pushes along its path whatever it feels.
``HandParams.person(f_max=32.0)`` (the campaign's)
    A person: f_max defaults to the paper's observed maxima (motion I: F_left = 32.14 N,
    F_right = 30.85 N at t = 6 s), and a reaction. The hand estimates the stiffness it
    feels, ``k_felt = d|F| / dx`` over the last ``window`` (50 ms; dx = the end
    effector's travel along the push direction); when k_felt stays above
    ``react_stiffness`` (1000 N/m, between the arm's 100 and 3000 N/m) with |F| above
    ``react_force`` (10 N) for ``reaction_time`` (0.2 s, in the 0.15-0.25 s of a person's
    reaction), the hand backs off: its anchor moves to where the end effector is, within
    ``back_off_time`` (0.3 s), and stays there until the script's own path comes back
    closer to the start (the next release of the cycle), then follows the script again.

Seated patient (the workspace assumption): the patient sits in front of the two arms
(O_base, y forward, z up, origin between the two bases) and holds one handle in each hand;
the hands stay within a person's seated reach of the shoulders, about 0.6 m, and the
scripted paths move them at most 0.55 m from the arms' start poses (1.65 m for the
campaign's overshooting anchors, which stand for "pushing as hard as one can": the force
cap, not the anchor, limits the push).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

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
    react : bool
        The hand backs off when it feels the arm stiffen (see the module docstring).
    react_stiffness : float, N/m
    react_force : float, N
    reaction_time : float, s
    window : float, s
    back_off_time : float, s
    """

    stiffness: float = 500.0
    damping: float = 30.0
    f_max: float = 60.0
    react: bool = False
    react_stiffness: float = 1000.0
    react_force: float = 10.0
    reaction_time: float = 0.2
    window: float = 0.05
    back_off_time: float = 0.3

    def __post_init__(self) -> None:
        for name in ("stiffness", "damping", "f_max", "react_stiffness", "react_force",
                     "reaction_time", "window", "back_off_time"):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or not (v >= 0)
                    or (name != "f_max" and not math.isfinite(v))):
                raise ValueError(f"Expected hand `{name}` to be >= 0 (and finite), got {v!r}")
        if not isinstance(self.react, bool):
            raise ValueError(f"Expected hand `react` to be true or false, got {self.react!r}")
        if self.react and not self.window > 0:
            raise ValueError("a reacting hand needs `window` > 0 s")

    @classmethod
    def person(cls, f_max: float = 32.0, **kw) -> HandParams:
        """A person's hand: reacting, force limit ``f_max`` N (default: the paper's maxima)."""
        return cls(f_max=f_max, react=True, **kw)

    def with_(self, **kw) -> HandParams:
        """A copy with some fields changed."""
        return replace(self, **kw)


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
        dt = float(model.opt.timestep)
        p = self.params
        self._nwin = max(1, round(p.window / dt)) if p.react else 1
        self._hist_f = np.zeros(self._nwin)
        self._hist_x = np.zeros((self._nwin, 3))
        self._k = 0
        self._felt = 0.0  # time the felt stiffness has been above the threshold, s
        self._dt = dt
        self.reactions: list[float] = []  # times (s) the hand backed off
        # (t0, anchor at reaction, x at reaction, |x - home| then)
        self._back: tuple | None = None
        self._mag = 0.0  # |F| of the previous tick, N
        self._t = 0.0

    def _reaction(self, anchor, anchor_vel, x, mag, home):
        """Anchor and its velocity after the person's reaction (module docstring)."""
        p = self.params
        t = self._t
        i = self._k % self._nwin
        if self._k >= self._nwin:
            f_old = self._hist_f[i]
            x_old = self._hist_x[i]
            push = anchor - home
            npush = _norm(push)
            if npush > 1e-9 and self._back is None:
                dx = float((x - x_old) @ push) / npush
                df = mag - f_old
                stiff = df > 0 and (dx <= 0 or df / dx > p.react_stiffness)
                if stiff and mag >= p.react_force:
                    self._felt += self._dt
                else:
                    self._felt = 0.0
                if self._felt >= p.reaction_time:
                    self._back = (t, anchor.copy(), x.copy(), _norm(x - home))
                    self.reactions.append(t)
                    self._felt = 0.0
        self._hist_f[i] = mag
        self._hist_x[i] = x
        self._k += 1
        if self._back is None:
            return anchor, anchor_vel
        t0, a0, x0, r0 = self._back
        if _norm(anchor - home) <= r0:
            self._back = None  # the script has come back past where the hand let go
            return anchor, anchor_vel
        s = min(1.0, (t - t0) / p.back_off_time) if p.back_off_time > 0 else 1.0
        sm = s * s * s * (10 - 15 * s + 6 * s * s)
        dsm = (30 * s * s * (1 - s) ** 2 / p.back_off_time) if 0 < s < 1 else 0.0
        return a0 + (x0 - a0) * sm, (x0 - a0) * dsm

    def apply(self, data, anchor: np.ndarray, anchor_vel: np.ndarray, *,
              home: np.ndarray | None = None, t: float | None = None) -> float:
        """Add the hand force at E to ``data.qfrc_applied``; returns |F| (N).

        anchor, anchor_vel : shape (3,), m and m/s, O_base. Call after ``qfrc_applied`` was
        cleared for this tick. ``home`` (3,) m: the anchor's start (needed by a reacting
        hand: the push direction is anchor - home); ``t`` s: the time of the tick.
        """
        mj = self._mj
        p = self.params
        x = data.site_xpos[self.site]
        mj.mj_jacSite(self.model, data, self._jacp, None, self.site)
        xdot = self._jacp @ data.qvel
        if p.react and home is not None:
            self._t = float(t) if t is not None else self._t + self._dt
            anchor, anchor_vel = self._reaction(np.asarray(anchor, float),
                                                np.asarray(anchor_vel, float), x.copy(),
                                                self._mag, np.asarray(home, float))
        F = p.stiffness * (anchor - x) + p.damping * (anchor_vel - xdot)
        mag = _norm(F)
        if mag > p.f_max:
            F *= p.f_max / mag
            mag = p.f_max
        self.force = F
        self._mag = mag
        data.qfrc_applied += self._jacp.T @ F
        data.mocap_pos[self.mocap] = anchor
        return mag


def _norm(v: np.ndarray) -> float:
    """Euclidean norm of a (3,) vector (a scalar sqrt: no np.linalg overhead per tick)."""
    return math.sqrt(float(v @ v))
