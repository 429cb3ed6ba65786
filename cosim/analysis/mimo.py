"""The CTC law linearised, and the MIMO closed loop at an operating point.

Part of cosim.analysis (see its package docstring).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np
import scipy.linalg

from plant.robot import PRISMATIC, Robot

from .linearize import OperatingPoint, _gain, _vector, state_names


# ====================================================================== CTC law linearisation
def gravity_jacobian(robot: Robot, q: Any) -> np.ndarray:
    """dg/dq analytically (the Hessian of the potential energy V = -sum m_k gamma . c_k).

    With z_i the world axis of joint i, p_i its origin, m_i and cbar_i the mass and CoM of
    the subtree from body i: g_i = -m_i gamma . (z_i x (cbar_i - p_i)) (revolute) or
    -m_i gamma . z_i (prismatic); a revolute joint j <= i rotates both free vectors, so
    dg_i/dq_j = -m_i gamma . (z_j x (z_i x (cbar_i - p_i))) (revolute i) or
    -m_i gamma . (z_j x z_i) (prismatic i); a prismatic j translates them: 0."""
    n = robot.dof
    q = _vector(q, n, "q")
    T = robot.forward_kinematics(q)
    gamma = robot.gravity
    masses = np.zeros(n + 1)
    coms = np.zeros((n + 1, 3))
    for k in range(n):
        link = robot.link(k)
        masses[k] = link["mass"]
        coms[k] = T[k, :3, :3] @ link["com"] + T[k, :3, 3]
    pay = robot.payload
    masses[n] = pay.mass
    coms[n] = T[n, :3, :3] @ pay.com + T[n, :3, 3]
    axes = np.array([T[k, :3, :3] @ robot.link(k)["axis"] for k in range(n)])
    types = robot.joint_types
    # subtree mass and first moment from body i outwards (payload rides on the last body)
    m_sub = np.cumsum(masses[::-1])[::-1][:n]
    mc_sub = np.cumsum((masses[:, None] * coms)[::-1], axis=0)[::-1][:n]
    G = np.zeros((n, n))
    for i in range(n):
        if m_sub[i] == 0.0:
            continue
        if types[i] == PRISMATIC:
            v = axes[i] * m_sub[i]
        else:
            v = np.cross(axes[i], mc_sub[i] - m_sub[i] * T[i, :3, 3])
        for j in range(i + 1):
            if types[j] == PRISMATIC:
                continue
            G[i, j] = -gamma @ np.cross(axes[j], v)
            G[j, i] = G[i, j]
    return G


@dataclass(frozen=True)
class LawLinearization:
    """tau ~ tau0 + Kx (x - x0) + Kr (r - r0) for the CTC law (eq. 4.13) about x0, r0,
    with r = [q_d, qd_d, qdd_d]. `method`: 'analytic' (at rest on the reference) or
    'central differences'."""

    tau0: np.ndarray
    Kx: np.ndarray
    Kr: np.ndarray
    method: str


def ctc_law(model: Robot, q: np.ndarray, qd: np.ndarray, q_d: np.ndarray, qd_d: np.ndarray,
            qdd_d: np.ndarray, kp: np.ndarray, kv: np.ndarray) -> np.ndarray:
    """Eq. 4.13: tau = M_hat(q)(qdd_d + K_v e' + K_p e) + C_hat(q, qd), e = q_d - q."""
    u = qdd_d + kv * (qd_d - qd) + kp * (q_d - q)
    return model.inverse_dynamics(q, qd, u)


def linearize_law(model: Robot, q: Any, qd: Any, q_d: Any, kp: Any, kv: Any, *,
                  qd_d: Any = None, qdd_d: Any = None, step: float = 1e-5) -> LawLinearization:
    """Linearise eq. 4.13 for the controller's `model`.

    tau = ID_hat(q, qd, u(q, qd)), so dtau/dq = dID_hat/dq|_u - M_hat K_p and
    dtau/dqd = dID_hat/dqd|_u - M_hat K_v. At rest on the reference (qd = 0, u = 0) the
    first terms are exact: dID/dq = dg/dq (`gravity_jacobian`) and dID/dqd = the viscous
    friction (Coriolis terms are quadratic in qd); elsewhere they are central differences."""
    n = model.dof
    q = _vector(q, n, "q")
    qd = _vector(qd, n, "qd")
    q_d = _vector(q_d, n, "q_d")
    qd_d = np.zeros(n) if qd_d is None else _vector(qd_d, n, "qd_d")
    qdd_d = np.zeros(n) if qdd_d is None else _vector(qdd_d, n, "qdd_d")
    kp = _gain(kp, n, "kp")
    kv = _gain(kv, n, "kv")
    u0 = qdd_d + kv * (qd_d - qd) + kp * (q_d - q)
    tau0 = model.inverse_dynamics(q, qd, u0)
    M = model.mass_matrix(q)
    viscous, coulomb = model.friction
    if not np.any(qd) and not np.any(u0):
        if np.any(coulomb > 0.0):
            raise ValueError(
                "Coulomb friction is not differentiable at qd = 0: the CTC law has no "
                "linearisation at rest (joint "
                f"'{model.joint_names[int(np.flatnonzero(coulomb > 0.0)[0])]}')"
            )
        dq = gravity_jacobian(model, q)
        dqd = np.diag(viscous)
        method = "analytic"
    else:
        if np.any((coulomb > 0.0) & (qd == 0.0)):
            raise ValueError("Coulomb friction is not differentiable at a joint with qd = 0")
        dq = np.zeros((n, n))
        dqd = np.zeros((n, n))
        for i in range(n):
            h = step * max(1.0, abs(q[i]))
            e = np.zeros(n)
            e[i] = h
            dq[:, i] = (model.inverse_dynamics(q + e, qd, u0)
                        - model.inverse_dynamics(q - e, qd, u0)) / (2 * h)
            h = step * max(1.0, abs(qd[i]))
            e[i] = h
            dqd[:, i] = (model.inverse_dynamics(q, qd + e, u0)
                         - model.inverse_dynamics(q, qd - e, u0)) / (2 * h)
        method = "central differences"
    Kx = np.hstack([dq - M * kp[None, :], dqd - M * kv[None, :]])
    Kr = np.hstack([M * kp[None, :], M * kv[None, :], M])
    return LawLinearization(tau0, Kx, Kr, method)


# ====================================================================== 3. MIMO closed loop
@dataclass
class MimoLoop:
    """The linearised plant closed by the linearised CTC law (reference input q_d)."""

    system: ct.StateSpace
    eigenvalues: np.ndarray
    stable: bool
    law: LawLinearization

    def characteristic_polynomial(self) -> np.ndarray:
        return np.real(np.poly(self.system.A))


def mimo_closed_loop(plant: ct.StateSpace, model: Robot, op: OperatingPoint, kp: Any, kv: Any,
                     *, q_d: Any = None) -> MimoLoop:
    """Close `plant` (from `linearize_fmu`/`linearize_core` at `op`) with the CTC law of
    `model` about the reference q_d (default: op.q, at rest). With the exact model and the
    plant linearised where it holds gravity, A_cl = [[0, I], [-K_p, -K_v]] (eq. 4.15).

    The law's torque at op must be op.tau (the plant was linearised there): for a
    mismatched model at rest use q_d = `holding_reference(...)`, where the loop is in
    equilibrium; anything else is an error rather than a silently inconsistent loop."""
    n = model.dof
    q_d = op.q if q_d is None else q_d
    law = linearize_law(model, op.q, op.qd, q_d, kp, kv)
    gap = np.max(np.abs(law.tau0 - op.tau))
    if gap > 1e-6 * max(1.0, float(np.max(np.abs(op.tau)))):
        raise ValueError(
            f"the CTC law gives tau = {np.round(law.tau0, 6).tolist()} at the operating point, "
            f"not the plant's op.tau = {np.round(op.tau, 6).tolist()} (max gap {gap:.3g}); "
            "linearise the plant at the law's torque, or choose q_d with holding_reference()"
        )
    A = plant.A + plant.B @ law.Kx
    B = plant.B @ law.Kr[:, :n]
    names = state_names(n)
    sys_cl = ct.ss(A, B, np.eye(2 * n), np.zeros((2 * n, n)), states=names,
                   inputs=[f"q_d[{k}]" for k in range(1, n + 1)], outputs=names,
                   name="ctc_mimo")
    eig = np.linalg.eigvals(A)
    return MimoLoop(sys_cl, eig, bool(np.all(eig.real < 0.0)), law)


def sampled_mimo_eigenvalues(plant: ct.StateSpace, law: LawLinearization, ts: float,
                             delay: int) -> np.ndarray:
    """Eigenvalues (z-plane) of the MIMO loop with the law sampled at ts (ZOH) and applied
    `delay` samples late: state [dx_k; tau_(k-1) ... tau_(k-delay)]."""
    nx, nu = plant.B.shape
    Ad, Bd, _ = _affine_zoh(plant.A, plant.B, np.zeros(nx), ts)
    if delay == 0:
        return np.linalg.eigvals(Ad + Bd @ law.Kx)
    m = nx + delay * nu
    F = np.zeros((m, m))
    F[:nx, :nx] = Ad
    F[:nx, nx + (delay - 1) * nu:] = Bd                   # the oldest stored torque acts
    F[nx:nx + nu, :nx] = law.Kx                           # the newest is computed from x_k
    for i in range(1, delay):
        F[nx + i * nu:nx + (i + 1) * nu, nx + (i - 1) * nu:nx + i * nu] = np.eye(nu)
    return np.linalg.eigvals(F)


def _affine_zoh(A: np.ndarray, B: np.ndarray, f0: np.ndarray, ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of dx' = A dx + B dtau + f0 (tau held over a step)."""
    nx, nu = B.shape
    aug = np.zeros((nx + nu + 1, nx + nu + 1))
    aug[:nx, :nx] = A
    aug[:nx, nx:nx + nu] = B
    aug[:nx, -1] = f0
    E = scipy.linalg.expm(aug * ts)
    return E[:nx, :nx], E[:nx, nx:nx + nu], E[:nx, -1]
