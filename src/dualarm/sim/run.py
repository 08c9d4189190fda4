"""simulate(): one scripted motion of both arms in MuJoCo, with the collision monitor.

Each 1 ms tick (``mj_step1`` / controls / ``mj_step2``, so every quantity is for the state
at time t):

1. the monitor judges the joint angles and velocities (``CollisionMonitor.step`` with
   ``qdot_left``, ``qdot_right`` and ``saturated`` = a joint torque of either arm was at
   its limit in the previous tick): dc, pair, state, K, threshold, repulsion force;
2. the commands are applied (``monitor=True``): the stiffness, the repulsion force
   (``J^T F`` at the end effectors by default, or at the witness points, added to the
   impedance torques), and in state ``"stop"`` the protective stop hold
   (:meth:`CartesianImpedance.hold`, which keeps the repulsion) instead of the impedance
   law; with
   ``monitor=False`` both arms keep ``k_safe`` = 100 N/m and nothing else (the monitor is
   still computed and logged, so the log shows what it would have done);
3. each tester hand adds its spring-damper force at its end effector; each controller
   sets its joint torques;
4. MuJoCo contacts between a left and a right geom are counted.

The log's command columns (dualarm.logs) hold ``threshold`` (m, df in effect) and
``repulsion_left``, ``repulsion_right`` (N, O_base), the commanded repulsion force (what
was applied only with ``monitor=True``).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm.distance.system import DualArmSystem
from dualarm.logs import (
    LOG_COLUMNS,
    Log,
    link_columns,
    link_pair_names,
    log_system,
    pair_code,
    write_log,
)
from dualarm.monitor import CollisionMonitor, StiffnessPolicy, settings_record
from dualarm.sim.controller import CartesianImpedance, ImpedanceGains
from dualarm.sim.model import (
    ModelSpec,
    build_model,
    default_geometry,
    segment_bodies,
    shoulder_bodies,
)
from dualarm.sim.motions import Motion, get_motion
from dualarm.sim.tester import HandParams, TesterHand

__all__ = ["SimResult", "arm_geoms", "contact_geoms", "simulate"]


def arm_geoms(model) -> tuple[np.ndarray, np.ndarray]:
    """Geom ids of the left and right arms' capsules (AB, BC, CD, DE order), each (4,)."""
    import mujoco

    out = []
    for side in ("left", "right"):
        out.append(np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM,
                                               f"{side}_{s}") for s in ("AB", "BC", "CD",
                                                                        "DE")]))
    return out[0], out[1]


def contact_geoms(model) -> dict[int, tuple[str, str]]:
    """Every left/right contact geom: id -> ("L" or "R", label); the label is the segment
    (e.g. "CD") of a capsule, the body of a mesh geom (e.g. "link5") or the link of a
    per-link shape (e.g. "lbr_link_5")."""
    import mujoco

    out = {}
    for g in range(model.ngeom):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        side, _, rest = name.partition("_")
        if side not in ("left", "right"):
            continue
        if rest.startswith("mesh"):
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY,
                                     int(model.geom_bodyid[g])) or rest
            label = body.partition("_")[2]
        elif rest.startswith(("poly_", "cap_")):
            label = rest.partition("_")[2]
        else:
            label = rest
        out[g] = ("L" if side == "left" else "R", label)
    return out


@dataclass
class SimResult:
    """What :func:`simulate` returns.

    Attributes
    ----------
    motion : str
    log : Log
        One row per tick (all columns of dualarm.logs).
    monitor_applied : bool
        Whether the commanded stiffness was applied (False for ``monitor=False``).
    policy : str
    contact_ticks : int
        Ticks in which MuJoCo reported contact between a left and a right geom.
    first_contact : float, s
        Time of the first such tick (NaN: never).
    contact_pairs : set of str
        Pairs of the geoms that touched: capsule pair codes (e.g. "DE-D'E'"), for mesh
        geometry "link5-link6'" (left body - right body), for the per-link shapes the
        links, e.g. "lbr_link_5-lbr_link_6'".
    touching : ndarray, (n,) bool
        Per tick: MuJoCo reported a left-right contact.
    geometry : "capsules", "meshes" or "links"
    min_geom_distance : float, m
        Meshes and links: the smallest distance between a left and a right contact geom
        whose gap the motion can change (every pair but those of two shoulder links, the
        base and links turning only about AB: ``dualarm.sim.model.shoulder_bodies``, a
        constant of the mounting); MuJoCo's ``mj_geomDistance`` on the convex shapes,
        every 10th tick, capped at 1 m; NaN for capsules. A hull contains its mesh, so for
        meshes this is <= the true mesh-to-mesh distance of those links.
    min_geom_pair : str
        The links at ``min_geom_distance``, e.g. "link1-base'" (left - right; "" for
        capsules).
    max_penetration : float, m
        Deepest left-right contact (0 when none).
    reactions : int
        Times a reacting tester hand backed off (both hands).
    threshold, repulsion_left, repulsion_right : ndarray, (n,) m and (n, 3) N
        The monitor's threshold and commanded repulsion per tick.
    wall_time : float, s
    path : Path or None
        The CSV written, if any.
    """

    motion: str
    log: Log
    monitor_applied: bool
    policy: str
    contact_ticks: int = 0
    first_contact: float = math.nan
    contact_pairs: set = field(default_factory=set)
    touching: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    max_penetration: float = 0.0
    reactions: int = 0
    geometry: str = "capsules"
    min_geom_distance: float = math.nan
    min_geom_pair: str = ""
    threshold: np.ndarray = field(default_factory=lambda: np.zeros(0))
    repulsion_left: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    repulsion_right: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    wall_time: float = 0.0
    path: Path | None = None

    @property
    def contact(self) -> bool:
        """True if the arms touched in MuJoCo."""
        return self.contact_ticks > 0

    def summary(self) -> dict:
        """Figures of the run: dc at the start and its minimum (m), when (s), the closest pair
        there, max forces (N), detections (entries into "detected"), the first one (s) and
        the forces then (N), contact with MuJoCo (ticks, first time, pairs)."""
        log = self.log
        k = int(np.nanargmin(log.dc))
        st = np.asarray(log.state, dtype=object)
        det = st == "detected"
        entries = int(np.count_nonzero(det[1:] & ~det[:-1]) + (1 if det[:1].any() else 0))
        k_det = int(np.argmax(det)) if det.any() else -1
        first_det = float(log.t[k_det]) if k_det >= 0 else math.nan
        return {
            "motion": self.motion,
            "monitor": "on" if self.monitor_applied else "off",
            "policy": self.policy,
            "dc_start": float(log.dc[0]),
            "dc_min": float(log.dc[k]),
            "t_dc_min": float(log.t[k]),
            "pair_at_min": pair_code(int(log.pair[k, 0]), int(log.pair[k, 1])),
            "force_left_max": float(np.nanmax(log.force_left)),
            "force_right_max": float(np.nanmax(log.force_right)),
            "detections": entries,
            "first_detection": first_det,
            "force_left_at_detection": float(log.force_left[k_det]) if k_det >= 0 else math.nan,
            "force_right_at_detection": (float(log.force_right[k_det]) if k_det >= 0
                                         else math.nan),
            "detected_time": float(np.count_nonzero(det) * (log.t[1] - log.t[0])
                                   if len(log) > 1 else 0.0),
            "contact": self.contact,
            "contact_ticks": self.contact_ticks,
            "first_contact": self.first_contact,
            "contact_pairs": ",".join(sorted(self.contact_pairs)),
            "stop_time": float(np.count_nonzero(st == "stop") * (log.t[1] - log.t[0])
                               if len(log) > 1 else 0.0),
            "threshold_max": (float(np.nanmax(self.threshold)) if self.threshold.size
                              else math.nan),
            "repulsion_max": (float(np.max(np.linalg.norm(self.repulsion_left, axis=1)))
                              if self.repulsion_left.size else 0.0),
            "reactions": self.reactions,
            "max_penetration": self.max_penetration,
            "geometry": self.geometry,
            "min_geom_distance": self.min_geom_distance,
            "min_geom_pair": self.min_geom_pair,
        }


class _Progress:
    """A one-line progress bar on stderr (no dependency)."""

    def __init__(self, label: str, total: float, enabled: bool) -> None:
        self.label = label
        self.total = total
        self.enabled = enabled
        self._last = -1
        self._t0 = time.perf_counter()
        # on a terminal: one line redrawn every 2 %; in a file or CI log: a line per 25 %
        self._tty = sys.stderr.isatty()
        self._step = 2 if self._tty else 25

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        frac = min(1.0, t / self.total) if self.total > 0 else 1.0
        pct = int(frac * 100 / self._step) * self._step
        if pct == self._last:
            return
        self._last = pct
        n = int(frac * 30)
        el = time.perf_counter() - self._t0
        start, end = ("\r", "") if self._tty else ("", "\n")
        sys.stderr.write(f"{start}{self.label} [{'#' * n}{'.' * (30 - n)}] {pct:3d}% "
                         f"t = {t:5.1f}/{self.total:.1f} s ({el:4.1f} s){end}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self._tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def simulate(system: DualArmSystem, motion: str | Motion, policy: str | StiffnessPolicy =
             "paper", *, monitor: bool = True, duration: float | None = None,
             progress: bool = True, log_path: str | Path | None = None,
             overwrite: bool = False,
             hand: HandParams | None = None, gains: ImpedanceGains | None = None,
             spec: ModelSpec | None = None, repulsion_at: str = "ee",
             geometry: str | None = None) -> SimResult:
    """Simulate one motion of the paper's test.

    Parameters
    ----------
    system : DualArmSystem
        Arms, mounting, radii (capsules), threshold df and pairs of the monitor.
    motion : "I", "II", "III", a session "I1".."III4", or Motion
        By name: from the motion table for the system's arms
        (dualarm.sim.motions.motion_table: the iiwa 7 or the iiwa 14 one).
    policy : a name in dualarm.monitor.POLICIES or StiffnessPolicy
        The monitor's policy.
    monitor : bool
        Apply the monitor's commands (True) or keep k_safe and only log the monitor.
    duration : float, s, optional
        Simulated time (default: the motion's length). Shorter cuts the motion off.
    progress : bool
        Draw a progress bar on stderr.
    log_path : path, optional
        Also write the log there (CSV, dualarm.logs format); a file that exists is refused
        (FileExistsError) unless ``overwrite=True``.
    hand, gains, spec : optional
        Tester hand, impedance controller and model parameters (defaults documented in
        dualarm.sim.tester, .controller and .model).
    geometry : "capsules", "meshes", "links" or None
        Contact geometry of the MuJoCo model (dualarm.sim.model): meshes need arms with
        collision meshes (``Arm.links``, URDF arms), links a per-link model of the arms
        (``dualarm.sim.model.link_shapes``). None (default): meshes when both arms have
        them, else links for a per-link system, else capsules
        (dualarm.sim.model.default_geometry).
    repulsion_at : "ee" or "witness"
        Where the repulsion force is applied: at each end effector (default), through the
        impedance controller's own position Jacobian, or at the witness points. Measured
        (motion II, 150 N reacting tester, repulsion policy): at the witness points the
        force on the forearm is absorbed by the position task's 4-D null space, the wrist
        is driven to its joint limit and the arms touch; at the end effector they stay
        0.25 m apart.

    Returns
    -------
    SimResult
        ``result.log`` has one row per 1 ms tick: t (s), q (rad), key points B..E (m),
        forces |F| of the hands (N), d, dc (m), pair, state, applied stiffness (N/m), fault.
    """
    import mujoco

    if repulsion_at not in ("ee", "witness"):
        raise ValueError(f"Expected `repulsion_at` to be 'ee' or 'witness', got "
                         f"{repulsion_at!r}")
    if log_path is not None and not overwrite and Path(log_path).exists():
        raise FileExistsError(f"{log_path} exists; a log is never overwritten unless "
                              "`overwrite=True`")   # before the run, not after it
    mo = get_motion(motion, system=system)
    pol = policy if isinstance(policy, StiffnessPolicy) else StiffnessPolicy(kind=policy)
    if duration is None:
        duration = mo.duration
    duration = float(duration)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"Expected `duration` > 0 s, got {duration!r}")
    if geometry is None:
        geometry = default_geometry(system)
    scene = _Scene.build(system, mo, spec, gains, hand, geometry)
    model, data, ctl = scene.model, scene.data, scene.ctl
    mon = CollisionMonitor(system, pol)
    dt = float(model.opt.timestep)
    n = round(duration / dt) + 1
    T = np.arange(n) * dt
    anchor_l, anchor_r, vel_l, vel_r = mo.paths(T)
    anchor_l += scene.x0[0]
    anchor_r += scene.x0[1]
    rec = _Record(n)
    res = SimResult(motion=mo.name, log=Log.empty(0), monitor_applied=bool(monitor),
                    policy=pol.kind, geometry=geometry)
    bar = _Progress(f"motion {mo.name:>3}{'' if monitor else ' (no monitor)'}", duration,
                    progress)
    saturated = False
    t_wall = time.perf_counter()
    try:
        for k in range(n):
            t = float(T[k])
            mujoco.mj_step1(model, data)
            rec.ql[k] = data.qpos[ctl[0].qadr]
            rec.qr[k] = data.qpos[ctl[1].qadr]
            tick = mon.step(t, rec.ql[k], rec.qr[k], qdot_left=data.qvel[ctl[0].dof],
                            qdot_right=data.qvel[ctl[1].dof], saturated=saturated)
            K = (tick.stiffness_left, tick.stiffness_right) if monitor else \
                (pol.k_safe, pol.k_safe)
            data.qfrc_applied[:] = 0.0
            rec.fl[k] = scene.hands[0].apply(data, anchor_l[k], vel_l[k], home=scene.x0[0],
                                             t=t)
            rec.fr[k] = scene.hands[1].apply(data, anchor_r[k], vel_r[k], home=scene.x0[1],
                                             t=t)
            extra = (scene.repulsion_torques(tick.force_left, rec.ql[k], rec.qr[k],
                                             repulsion_at) if monitor else (None, None))
            if monitor and tick.state == "stop":  # the hold keeps the repulsion
                ctl[0].hold(data, extra[0])
                ctl[1].hold(data, extra[1])
            else:
                ctl[0].torque(data, K[0], dt, extra[0])
                ctl[1].torque(data, K[1], dt, extra[1])
            saturated = ctl[0].saturated or ctl[1].saturated
            rec.store(k, tick, K)
            rec.touch[k] = scene.record_contacts(res, t)
            if geometry != "capsules" and k % 10 == 0:
                scene.record_min_gap(res)
            mujoco.mj_step2(model, data)
            if k % 50 == 0:
                bar.update(t)
        bar.update(duration)
    finally:
        bar.close()
    res.threshold = rec.thr
    res.touching = rec.touch
    res.repulsion_left = rec.rep
    res.repulsion_right = -rec.rep
    res.reactions = len(scene.hands[0].reactions) + len(scene.hands[1].reactions)
    res.log = rec.log(system, T)
    res.wall_time = time.perf_counter() - t_wall
    if log_path is not None:
        # the rows' verdicts are the monitor's (applied or not): the log records its settings
        write_log(log_path, res.log, system=log_system(system, monitor=settings_record(pol, 0.0)),
                  overwrite=overwrite)
        res.path = Path(log_path)
    return res


_SEGMENT_INDEX = {s: i for i, s in enumerate(("AB", "BC", "CD", "DE"))}


def _body_id(model, side: str, m: int) -> int:
    """MuJoCo id of chain body ``m`` of one arm (0: the base)."""
    import mujoco

    name = f"{side}_base" if m == 0 else f"{side}_link{m}"
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


@dataclass
class _Scene:
    """The MuJoCo model of one run, its controllers and hands, and the geom bookkeeping
    the loop needs."""

    system: DualArmSystem
    geometry: str
    model: object
    data: object
    ctl: list
    hands: list
    x0: list
    side_of: dict
    moving: list
    seg_body: list
    fromto: np.ndarray = field(default_factory=lambda: np.zeros(6))

    @classmethod
    def build(cls, system: DualArmSystem, mo: Motion, spec, gains, hand,
              geometry: str) -> _Scene:
        import mujoco

        model = build_model(system, spec, geometry=geometry)
        data = mujoco.MjData(model)
        ctl = [CartesianImpedance(model, s, gains) for s in ("left", "right")]
        hands = [TesterHand(model, s, hand) for s in ("left", "right")]
        q0 = (mo.q_left, mo.q_right)
        system.left.check_q(q0[0], name=f"motion {mo.name} q_left")
        system.right.check_q(q0[1], name=f"motion {mo.name} q_right")
        for c, q in zip(ctl, q0, strict=True):
            data.qpos[c.qadr] = q
        mujoco.mj_forward(model, data)
        for c in ctl:
            c.reset(data)
        side_of = contact_geoms(model)
        arms = (("left", system.left), ("right", system.right))
        # left-right geom pairs whose gap the motion can change: a pair of geoms both on
        # shoulder bodies (the base, and links that only turn about the line AB:
        # dualarm.sim.model.shoulder_bodies) is a constant of the mounting; it is left out
        # of min_geom_distance (MuJoCo still reports its contacts; the two bases, both
        # welded to the world, it never collides)
        shoulder = {_body_id(model, side, b) for side, arm in arms
                    for b in shoulder_bodies(arm)}
        on_shoulder = {g: int(model.geom_bodyid[g]) in shoulder for g in side_of}
        moving = [(ga, gb) for ga, (sa, _) in side_of.items() if sa == "L"
                  for gb, (sb, _) in side_of.items() if sb == "R"
                  and not (on_shoulder[ga] and on_shoulder[gb])]
        seg_body = [[_body_id(model, side, m) for m in segment_bodies(arm)]
                    for side, arm in arms]
        return cls(system=system, geometry=geometry, model=model, data=data, ctl=ctl,
                   hands=hands, x0=[c.x_home.copy() for c in ctl], side_of=side_of,
                   moving=moving, seg_body=seg_body)

    def repulsion_torques(self, f_rep, ql, qr, repulsion_at: str) -> tuple:
        """The joint torques (left, right) of the commanded repulsion ``f_rep`` (3,) N on
        the left arm (its opposite on the right), at the end effectors or the witness
        points; (None, None) when it is zero."""
        if not (f_rep[0] or f_rep[1] or f_rep[2]):
            return None, None
        ctl, data = self.ctl, self.data
        F = np.asarray(f_rep)
        if repulsion_at == "witness":
            w = self.system.min_distance(ql, qr, check_limits=False)
            i, j = (int(v) for v in w.pair)
            return (ctl[0].repulsion_torque(data, F, w.left_point, self.seg_body[0][i]),
                    ctl[1].repulsion_torque(data, -F, w.right_point, self.seg_body[1][j]))
        return (ctl[0].repulsion_torque(data, F, ctl[0].position(data), ctl[0].ee_body),
                ctl[1].repulsion_torque(data, -F, ctl[1].position(data), ctl[1].ee_body))

    def record_contacts(self, res: SimResult, t: float) -> bool:
        """Add this tick's left-right contacts to ``res``; whether there was one."""
        data = self.data
        touched = False
        for c in range(data.ncon):
            con = data.contact[c]
            a = self.side_of.get(int(con.geom1))
            b = self.side_of.get(int(con.geom2))
            if a is None or b is None or a[0] == b[0]:
                continue
            if con.dist > 0:
                continue
            touched = True
            left, right = (a, b) if a[0] == "L" else (b, a)
            if self.geometry == "capsules":
                res.contact_pairs.add(pair_code(_SEGMENT_INDEX[left[1]],
                                                _SEGMENT_INDEX[right[1]]))
            else:
                res.contact_pairs.add(f"{left[1]}-{right[1]}'")
            res.max_penetration = max(res.max_penetration, -float(con.dist))
        if touched:
            if res.contact_ticks == 0:
                res.first_contact = t
            res.contact_ticks += 1
        return touched

    def record_min_gap(self, res: SimResult) -> None:
        """Lower ``res.min_geom_distance`` to this tick's smallest moving hull gap."""
        import mujoco

        for ga, gb in self.moving:
            dist = mujoco.mj_geomDistance(self.model, self.data, ga, gb, 1.0, self.fromto)
            if math.isnan(res.min_geom_distance) or dist < res.min_geom_distance:
                res.min_geom_distance = float(dist)
                res.min_geom_pair = f"{self.side_of[ga][1]}-{self.side_of[gb][1]}'"


class _Record:
    """The per-tick columns of one run (n ticks)."""

    def __init__(self, n: int) -> None:
        self.ql = np.empty((n, 7))
        self.qr = np.empty((n, 7))
        self.fl = np.empty(n)
        self.fr = np.empty(n)
        self.d = np.empty(n)
        self.dc = np.empty(n)
        self.pair = np.empty((n, 2), dtype=np.int64)
        self.elements = np.full((n, 2), -1, dtype=np.int64)
        self.state = np.empty(n, dtype=object)
        self.kl = np.empty(n)
        self.kr = np.empty(n)
        self.fault = np.empty(n, dtype=object)
        self.thr = np.empty(n)
        self.rep = np.zeros((n, 3))
        self.touch = np.zeros(n, dtype=bool)

    def store(self, k: int, tick, K: tuple[float, float]) -> None:
        """Row ``k`` from the monitor's tick and the applied stiffness ``K``."""
        self.rep[k] = tick.force_left
        self.thr[k] = tick.threshold
        self.d[k], self.dc[k] = tick.distance, tick.clearance
        self.pair[k] = tick.pair
        self.elements[k] = tick.elements
        self.state[k] = tick.state
        self.kl[k], self.kr[k] = K
        self.fault[k] = tick.fault

    def log(self, system: DualArmSystem, T: np.ndarray) -> Log:
        """The run's log (key points B..E from the recorded joint angles; the closest links,
        ``link_pair``, for a per-link system)."""
        key_l, key_r = system.key_points(self.ql, self.qr, check_limits=False)
        links = link_columns(system)
        return Log(t=T, q_left=self.ql, q_right=self.qr, key_left=key_l[:, 1:],
                   key_right=key_r[:, 1:], force_left=self.fl, force_right=self.fr,
                   d=self.d, dc=self.dc, pair=self.pair, state=self.state,
                   stiffness_left=self.kl, stiffness_right=self.kr, fault=self.fault,
                   threshold=self.thr, repulsion_left=self.rep,
                   repulsion_right=-self.rep + 0.0,
                   link_pair=link_pair_names(system, self.elements) if links else None,
                   present=LOG_COLUMNS + links)
