"""Torque-level Cartesian impedance control of one arm's end-effector position.

Per 1 ms tick, with J the (3, 7) position Jacobian of the end effector E, M the (7, 7) joint
inertia, ``Lambda = (J M^-1 J^T)^-1`` the (3, 3) task-space inertia::

    F      = K (x_d - x) - D xdot                       N, end-effector force
    D      = V diag(2 zeta sqrt(K lambda_k)) V^T         N s/m, Lambda = V diag(lambda) V^T
    tau    = J^T F + N^T tau_0 + b(q, qdot)              N m, clipped to the torque limits
    tau_0  = -D_null qdot - K_null (q - q_0)             N m, null-space posture damping
    N^T    = I - J^T Jbar^T,  Jbar = M^-1 J^T Lambda     dynamically consistent projector

``b`` is MuJoCo's ``qfrc_bias`` (gravity, Coriolis and centrifugal torques): the arm is
exactly gravity compensated. ``K`` (N/m, isotropic) is what the monitor commands each tick;
``zeta`` = 0.7 is the damping ratio (KUKA's default for its Cartesian impedance mode). The
eigenvalues of Lambda are clipped to [0.2, 50] kg so D stays bounded near singularities.
The null space of the 3-D position task is 4-dimensional (the elbow and the hand's
orientation); ``tau_0`` damps it and holds it weakly near the initial posture ``q_0``.

The set point ``x_d`` (``setpoint`` option):

``"continuous"`` (default)
    ``x_d`` starts at the end-effector position at the start of the motion (the arm springs
    back to it, so the tester pushes against ``K |x - x_d|``). When the commanded stiffness
    changes from ``K_old`` to ``K_new``, ``x_d`` moves along ``x_d - x`` so that the spring
    force is unchanged: ``x_d <- x + (K_old / K_new)(x_d - x)``. A switch to 3000 N/m thus
    makes every further millimetre cost 3 N instead of 0.1 N (the force to move on rises
    sharply and the arms stop approaching) without a force jump in the switching tick.
    While K is back at its lowest value the set point relaxes to the initial one with time
    constant ``tau_home`` (1 s), so the arm returns to its start pose however often the
    stiffness toggled.
``"fixed"``
    ``x_d`` stays at the initial end-effector position whatever K does: a switch from 100 to
    3000 N/m at a displacement dx makes the force jump by 2900 dx in one tick (what the
    ``smooth`` monitor policy is designed against).

The monitor's repulsion force F_r (policies "repulsion", "combined") is added as
``J_w^T F_r`` with J_w the position Jacobian of the witness point on its link
(:meth:`CartesianImpedance.repulsion_torque`), before the torques are clipped. A protective
stop replaces the impedance law by :meth:`CartesianImpedance.hold`: a joint-space PD that
holds the joint angles of the stop's onset (zero reference velocity), gravity compensated,
plus the repulsion, clipped to the torque limits (so a push beyond what the motors can hold
still moves the arm). The hold does not extrapolate the joint velocity at the onset: that
velocity is the tester's push (the set point is static), and a braking reference starting
from it would follow a fast push into contact (docs/guides/simulation.md, "The protective
stop's hold").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dualarm.names import SETPOINT_MODES

__all__ = ["SETPOINT_MODES", "CartesianImpedance", "ImpedanceGains", "impedance_reference"]



@njit(cache=True)
def _eig3(A, w, V):
    """Eigen-decomposition of a symmetric (3, 3) matrix by cyclic Jacobi rotations.

    Writes eigenvalues w (3,) and eigenvectors V (3, 3) (columns); A is overwritten.
    """
    for i in range(3):
        for j in range(3):
            V[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(50):
        off = A[0, 1] ** 2 + A[0, 2] ** 2 + A[1, 2] ** 2
        if off <= 1e-30 * (A[0, 0] ** 2 + A[1, 1] ** 2 + A[2, 2] ** 2) or off == 0.0:
            break
        for p in range(2):
            for q in range(p + 1, 3):
                if A[p, q] == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * A[p, q])
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1))
                c = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(3):  # A <- A G
                    akp, akq = A[k, p], A[k, q]
                    A[k, p] = c * akp - sn * akq
                    A[k, q] = sn * akp + c * akq
                for k in range(3):  # A <- G^T A
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k] = c * apk - sn * aqk
                    A[q, k] = sn * apk + c * aqk
                for k in range(3):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - sn * vkq
                    V[k, q] = sn * vkp + c * vkq
    for i in range(3):
        w[i] = A[i, i]


@njit(cache=True)
def _impedance(J, M, qd, q, q0, x, x_d, K, bias, tau_max, gv, F, tau):
    """The control law of the module docstring; writes F (3,) N and tau (7,) N m.

    J (3, 7), M (7, 7) SPD, qd, q, q0, bias, tau_max (7,), x, x_d (3,), K N/m,
    gv = (zeta, null damping, null stiffness, lambda_min, lambda_max). No allocation of
    size beyond 7 x 7; Cholesky and Jacobi are written out (numba's LAPACK needs scipy).
    """
    n = 7
    zeta, dn, kn, lmin, lmax = gv[0], gv[1], gv[2], gv[3], gv[4]
    # Cholesky M = L L^T
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = np.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    # X = M^-1 J^T (7, 3)
    X = np.empty((n, 3))
    for c in range(3):
        y = np.empty(n)
        for i in range(n):
            acc = J[c, i]
            for k in range(i):
                acc -= L[i, k] * y[k]
            y[i] = acc / L[i, i]
        for i in range(n - 1, -1, -1):
            acc = y[i]
            for k in range(i + 1, n):
                acc -= L[k, i] * X[k, c]
            X[i, c] = acc / L[i, i]
    A = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for k in range(n):
                acc += J[a, k] * X[k, b]
            A[a, b] = acc
    for a in range(3):
        for b in range(a + 1, 3):
            m = 0.5 * (A[a, b] + A[b, a])
            A[a, b] = m
            A[b, a] = m
    w = np.empty(3)
    V = np.empty((3, 3))
    _eig3(A, w, V)
    lam = np.empty(3)
    dg = np.empty(3)
    for k in range(3):
        wk = min(max(w[k], 1.0 / lmax), 1.0 / lmin)
        lam[k] = 1.0 / wk
        dg[k] = 2.0 * zeta * np.sqrt(K * lam[k])
    xdot = np.zeros(3)
    for a in range(3):
        for k in range(n):
            xdot[a] += J[a, k] * qd[k]
    Lam = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            acc_l = 0.0
            acc_d = 0.0
            for k in range(3):
                acc_l += V[a, k] * lam[k] * V[b, k]
                acc_d += V[a, k] * dg[k] * V[b, k]
            Lam[a, b] = acc_l
            A[a, b] = acc_d  # A now holds D
    for a in range(3):
        F[a] = K * (x_d[a] - x[a])
        for b in range(3):
            F[a] -= A[a, b] * xdot[b]
    # null space: tau_null = tau0 - J^T (Jbar^T tau0), Jbar = X Lam
    tau0 = np.empty(n)
    for i in range(n):
        tau0[i] = -dn * qd[i] - kn * (q[i] - q0[i])
    xt = np.zeros(3)  # X^T tau0
    for c in range(3):
        for k in range(n):
            xt[c] += X[k, c] * tau0[k]
    ft = np.zeros(3)  # Lam X^T tau0
    for a in range(3):
        for b in range(3):
            ft[a] += Lam[a, b] * xt[b]
    for i in range(n):
        t = tau0[i] + bias[i]
        for a in range(3):
            t += J[a, i] * (F[a] - ft[a])
        tau[i] = min(max(t, -tau_max[i]), tau_max[i])


def impedance_reference(J, M, qd, q, q0, x, x_d, K, bias, tau_max, gv):
    """Plain NumPy version of the compiled control law (for tests); returns (F, tau)."""
    zeta, dn, kn, lmin, lmax = gv
    Minv_JT = np.linalg.solve(M, J.T)
    w, V = np.linalg.eigh(J @ Minv_JT)
    lam = 1.0 / np.clip(w, 1.0 / lmax, 1.0 / lmin)
    Lam = (V * lam) @ V.T
    D = (V * (2.0 * zeta * np.sqrt(K * lam))) @ V.T
    F = K * (x_d - x) - D @ (J @ qd)
    tau0 = -dn * qd - kn * (q - q0)
    tau = J.T @ F + tau0 - J.T @ ((Minv_JT @ Lam).T @ tau0) + bias
    return F, np.clip(tau, -tau_max, tau_max)


@dataclass(frozen=True)
class ImpedanceGains:
    """Gains of :class:`CartesianImpedance` (SI units).

    Attributes
    ----------
    zeta : float
        Damping ratio of the Cartesian impedance.
    null_damping : float, N m s/rad
    null_stiffness : float, N m/rad
        Posture spring towards the initial joint angles, acting in the null space only.
    tau_home : float, s
        Relaxation time of the set point back to the initial one (``"continuous"``).
    setpoint : "continuous" or "fixed"
    lambda_min, lambda_max : float, kg
        Clip range of the task-space inertia eigenvalues used for D.
    hold_stiffness, hold_damping : float, N m/rad and N m s/rad
        Joint PD gains of the protective stop's hold (:meth:`CartesianImpedance.hold`):
        they hold the joint angles of the stop's onset and brake the joint velocity. The
        hold must not be softer than the stiffened impedance it replaces: 6000 N m/rad is
        above 3000 N/m x (1.3 m)^2 = 5070 N m/rad, the joint-space stiffness of the stiff
        Cartesian spring at the longest lever of an LBR (shoulder to flange stretched).
        At 1500 N m/rad the hold gives way where stiffening alone holds (docs/results.md,
        "The protective stop's hold stiffness").
    """

    zeta: float = 0.7
    null_damping: float = 2.0
    null_stiffness: float = 5.0
    tau_home: float = 1.0
    setpoint: str = "continuous"
    lambda_min: float = 0.2
    lambda_max: float = 50.0
    hold_stiffness: float = 6000.0
    hold_damping: float = 80.0

    def __post_init__(self) -> None:
        if self.setpoint not in SETPOINT_MODES:
            raise ValueError(f"Expected `setpoint` to be one of {SETPOINT_MODES}, got "
                             f"{self.setpoint!r}")
        for name in ("zeta", "null_damping", "null_stiffness", "tau_home", "lambda_min",
                     "lambda_max", "hold_stiffness", "hold_damping"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"Expected `{name}` to be finite and >= 0, got {v!r}")


class CartesianImpedance:
    """Cartesian impedance controller of one arm in a MuJoCo model.

    Parameters
    ----------
    model : mujoco.MjModel
    side : "left" or "right"
        Selects joints ``{side}_j1..7``, actuators ``{side}_m1..7`` and the site ``{side}_E``.
    gains : ImpedanceGains, optional

    Call :meth:`reset` with the data at the initial pose, then :meth:`torque` every tick.
    """

    def __init__(self, model, side: str, gains: ImpedanceGains | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.model = model
        self.side = side
        self.gains = gains or ImpedanceGains()
        jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{side}_j{i}")
                for i in range(1, 8)]
        if min(jids) < 0:
            raise ValueError(f"the model has no joints {side}_j1..7")
        self.dof = np.array([model.jnt_dofadr[j] for j in jids])
        self.qadr = np.array([model.jnt_qposadr[j] for j in jids])
        self.act = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                               f"{side}_m{i}") for i in range(1, 8)])
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{side}_E")
        self.ee_body = int(model.site_bodyid[self.site])
        if not (np.all(np.diff(self.dof) == 1) and np.all(np.diff(self.qadr) == 1)):
            raise ValueError(f"the {side} arm's joints must be consecutive in the model")
        self._ds = slice(int(self.dof[0]), int(self.dof[0]) + 7)
        self._qs = slice(int(self.qadr[0]), int(self.qadr[0]) + 7)
        self.tau_max = model.actuator_ctrlrange[self.act, 1].copy()
        self._jacp = np.zeros((3, model.nv))
        self._M = np.zeros((model.nv, model.nv))
        self.x_home = np.zeros(3)
        self.x_d = np.zeros(3)
        self.q0 = np.zeros(7)
        self.k = math.nan
        self.k_min = math.inf
        self.force = np.zeros(3)  # last commanded impedance force F, N
        self.saturated = False  # a joint torque was clipped in the last tick
        self._jacw = np.zeros((3, model.nv))
        self._hold_q = None  # the protective stop's latched joint angles (hold)
        self._gv = np.array([self.gains.zeta, self.gains.null_damping,
                             self.gains.null_stiffness, self.gains.lambda_min,
                             self.gains.lambda_max])

    def reset(self, data) -> None:
        """Take the current end-effector position as the set point, the joints as q_0."""
        self.x_home = data.site_xpos[self.site].copy()
        self.x_d = self.x_home.copy()
        self.q0 = data.qpos[self.qadr].copy()
        self.k = math.nan
        self.k_min = math.inf

    def position(self, data) -> np.ndarray:
        """End-effector position x, shape (3,), m (O_base)."""
        return data.site_xpos[self.site]

    def repulsion_torque(self, data, force, point, body: int) -> np.ndarray:
        """Joint torques (7,), N m, that exert ``force`` (3,) N at ``point`` (3,) m (O_base)
        fixed in MuJoCo body ``body``: J_p(point)^T F (the repulsion of the monitor)."""
        self._mj.mj_jac(self.model, data, self._jacw, None,
                        np.ascontiguousarray(point, dtype=np.float64), int(body))
        return self._jacw[:, self._ds].T @ np.asarray(force, dtype=np.float64)

    def hold(self, data, tau_extra=None) -> np.ndarray:
        """Protective stop: hold the joint angles of the stop's onset.

        A joint PD on the angles latched at the first call after :meth:`torque`, with zero
        reference velocity, gravity compensated, plus ``tau_extra`` (7,) N m (the
        monitor's repulsion, :meth:`repulsion_torque`), clipped to the torque limits::

            tau = b(q, qdot) + hold_stiffness (q_hold - q) - hold_damping qdot + tau_extra

        The arm is pushed, not driven: its set point is static, so the joint velocity at
        the onset is the push's, and the hold brakes it as hard as the gains and the
        torque limits allow (a push beyond what the motors hold still moves the arm).
        Returns the torques (7,), N m; also sets data.ctrl and ``saturated``.
        """
        g = self.gains
        q = data.qpos[self._qs]
        qd = data.qvel[self._ds]
        if self._hold_q is None:
            self._hold_q = q.copy()
        tau = (data.qfrc_bias[self._ds] + g.hold_stiffness * (self._hold_q - q)
               - g.hold_damping * qd)
        if tau_extra is not None:
            tau = tau + np.asarray(tau_extra, dtype=np.float64)
        tau = np.clip(tau, -self.tau_max, self.tau_max)
        self.saturated = bool(np.any(np.abs(tau) >= self.tau_max * (1 - 1e-9)))
        self.force[:] = 0.0
        data.ctrl[self.act] = tau
        return tau

    def torque(self, data, stiffness: float, dt: float, tau_extra=None) -> np.ndarray:
        """Joint torques (7,), N m, for the commanded stiffness (N/m); also sets data.ctrl.

        ``tau_extra`` (7,) N m (e.g. :meth:`repulsion_torque`) is added before the torques
        are clipped to the limits. Needs ``mj_forward`` (or the previous ``mj_step``) to
        have updated ``data``. Sets ``saturated`` (a joint torque at its limit).
        """
        self._hold_q = None
        mj = self._mj
        g = self.gains
        K = float(stiffness)
        x = data.site_xpos[self.site]
        # set point update (see the module docstring)
        if g.setpoint == "continuous":
            if math.isfinite(self.k) and K != self.k and K > 0:
                self.x_d = x + (self.k / K) * (self.x_d - x)
            self.k_min = min(self.k_min, K)
            if K <= self.k_min and g.tau_home > 0:
                self.x_d += (self.x_home - self.x_d) * min(1.0, dt / g.tau_home)
        self.k = K
        mj.mj_jacSite(self.model, data, self._jacp, None, self.site)
        mj.mj_fullM(self.model, data, self._M)
        tau = np.empty(7)
        ds = self._ds
        bias = data.qfrc_bias[ds]
        if tau_extra is not None:
            bias = bias + np.asarray(tau_extra, dtype=np.float64)
        _impedance(np.ascontiguousarray(self._jacp[:, ds]),
                   np.ascontiguousarray(self._M[ds, ds]), data.qvel[ds],
                   data.qpos[self._qs], self.q0, x, self.x_d, K, bias,
                   self.tau_max, self._gv, self.force, tau)
        self.saturated = bool(np.any(np.abs(tau) >= self.tau_max * (1 - 1e-9)))
        data.ctrl[self.act] = tau
        return tau
