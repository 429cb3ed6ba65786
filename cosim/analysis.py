"""Linear analysis of the computed-torque loop (thesis section 4.3, eqs. 4.10-4.21).

Computed torque turns the arm into n decoupled double integrators (eq. 4.10), so with an
exact model the PD outer loop gives the closed-loop polynomial s^2 + K_v s + K_p per joint
(eqs. 4.16-4.19). With every mass and inertia of the controller's model scaled by alpha,
M_hat = alpha M and C_hat = alpha C, so the loop broken at the plant input is exactly
alpha * L and the error obeys e'' + alpha K_v e' + alpha K_p e = (1 - alpha)(qdd_d + M^-1 C):
the gain margin of the sampled loop at alpha = 1 is the largest tolerable mass
over-estimate alpha_max.

Everything stays in state space: python-control's `tf * ss` products are non-minimal and
its `margin` reads the -180 deg phase of a double integrator at DC as a phase crossover
(a gain margin of ~1e-9 for the sampled loop without delay), so the margins here come from
our own crossing search on the state-space frequency response, checked against the
closed-loop eigenvalues on both sides of every reported margin.

Parts:
1. `linearize_fmu` / `linearize_core`: A, B of the plant at an operating point from the FMU's
   model-exchange directional derivatives, and from central differences of the core.
2. `joint_loop`: the per-joint loop, continuous or sampled (ZOH, z^-d computational delay),
   with alpha as a loop gain: poles, damping, natural frequency, margins, bandwidth, alpha_max.
3. `mimo_closed_loop`: the linearised plant closed by the linearised CTC law of a (possibly
   mismatched) model; its eigenvalues.
4. `step_prediction`: a small reference step run through a fixed-step sampled loop over the
   FMU (or the core) beside the exact linear prediction of the sampled loop.
5. `register(subparsers)`: the `soacosim analyze` command.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control as ct
import numpy as np
import scipy.linalg
import scipy.optimize

from plant.robot import PRISMATIC, Robot

# A generic pose of a 6-axis arm (no zero joint couplings, wrist away from its singularity).
NOMINAL_POSE_6 = (0.0, 0.3, -0.3, 0.0, 0.5, 0.0)
_MARGIN_CHECK = 1e-6      # relative step either side of a margin to confirm the stability change


# ====================================================================== operating points
def _vector(value: Any, n: int, what: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not a numeric vector ({exc})") from None
    if arr.size == 1 and n != 1:
        arr = np.full(n, arr[0])
    if arr.shape != (n,):
        raise ValueError(f"{what} must have {n} entries, got {arr.size}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"{what}[{bad[0] + 1}] is not finite: {arr[bad[0]]}")
    return arr


def _gain(value: Any, n: int, what: str) -> np.ndarray:
    """A diagonal gain (eqs. 4.17-4.18) as a per-joint vector; a scalar applies to every joint."""
    return _vector(value, n, what)


def default_pose(robot: Robot) -> np.ndarray:
    """NOMINAL_POSE_6 for a 6-DOF arm, else zeros; each moved into its joint range."""
    lim = robot.joint_limits.position
    q = np.array(NOMINAL_POSE_6) if robot.dof == 6 else np.zeros(robot.dof)
    mid = np.where(np.isfinite(lim).all(axis=1), lim.mean(axis=1), 0.0)
    inside = (q >= lim[:, 0]) & (q <= lim[:, 1])
    return np.where(inside, q, mid)


@dataclass(frozen=True)
class OperatingPoint:
    """A point (q, qd, tau) of the plant; tau is the actuator torque held there."""

    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.q, self.qd])


def operating_point(robot: Robot, q: Any = None, qd: Any = None, tau: Any = None
                    ) -> OperatingPoint:
    """Validate an operating point; the defaults are `default_pose`, at rest, and the torque
    of zero acceleration there (gravity holding at rest)."""
    n = robot.dof
    names = robot.joint_names
    q = default_pose(robot) if q is None else _vector(q, n, "operating point q")
    qd = np.zeros(n) if qd is None else _vector(qd, n, "operating point qd")
    lim = robot.joint_limits
    for k in range(n):
        lo, hi = lim.position[k]
        if not lo <= q[k] <= hi:
            raise ValueError(
                f"operating point q[{k + 1}] (joint '{names[k]}') = {q[k]:.6g} is outside "
                f"the joint range [{lo:.6g}, {hi:.6g}]"
            )
        if abs(qd[k]) > lim.velocity[k]:
            raise ValueError(
                f"operating point qd[{k + 1}] (joint '{names[k]}') = {qd[k]:.6g} exceeds "
                f"the velocity limit {lim.velocity[k]:.6g}"
            )
    if tau is None:
        tau = robot.inverse_dynamics(q, qd, np.zeros(n))
    else:
        tau = _vector(tau, n, "operating point tau")
    return OperatingPoint(q, qd, np.asarray(tau, dtype=float))


# ====================================================================== 1. plant linearisation
def state_names(n: int) -> list[str]:
    return [f"q[{k}]" for k in range(1, n + 1)] + [f"qd[{k}]" for k in range(1, n + 1)]


def _plant_ss(A: np.ndarray, B: np.ndarray, name: str) -> ct.StateSpace:
    n = B.shape[1]
    names = state_names(n)
    return ct.ss(A, B, np.eye(2 * n), np.zeros((2 * n, n)), states=names,
                 inputs=[f"tau[{k}]" for k in range(1, n + 1)], outputs=names, name=name)


def linearize_core(robot: Robot, op: OperatingPoint, *, step: float = 1e-5) -> ct.StateSpace:
    """A, B of x' = [qd; FD(q, qd, tau)] by central differences of the core's forward
    dynamics (the oracle for `linearize_fmu`). `step` is relative to max(1, |x_i|)."""
    n = robot.dof
    z0 = np.concatenate([op.q, op.qd, op.tau])
    J = np.zeros((n, 3 * n))
    for i in range(3 * n):
        h = step * max(1.0, abs(z0[i]))
        zp, zm = z0.copy(), z0.copy()
        zp[i] += h
        zm[i] -= h
        fp = robot.forward_dynamics(zp[:n], zp[n:2 * n], zp[2 * n:])
        fm = robot.forward_dynamics(zm[:n], zm[n:2 * n], zm[2 * n:])
        J[:, i] = (fp - fm) / (zp[i] - zm[i])
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :] = J[:, :2 * n]
    B = np.zeros((2 * n, n))
    B[n:, :] = J[:, 2 * n:]
    return _plant_ss(A, B, "plant_core_fd")


class _FmuME:
    """An FMU instantiated for model exchange at one operating point."""

    def __init__(self, path: str | Path) -> None:
        import fmpy
        from fmpy.fmi2 import FMU2Model

        self.md = fmpy.read_model_description(str(path))
        if self.md.modelExchange is None:
            raise ValueError(f"{path}: the FMU does not support model exchange")
        if not self.md.modelExchange.providesDirectionalDerivative:
            raise ValueError(f"{path}: the FMU does not provide directional derivatives")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.states = [d.variable.derivative.name for d in self.md.derivatives]
        self.ders = [d.variable.name for d in self.md.derivatives]
        self.nx = len(self.states)
        self._dir = fmpy.extract(str(path))
        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=self._dir,
                             modelIdentifier=self.md.modelExchange.modelIdentifier,
                             instanceName="soacosim_linearize")
        self.fmu.instantiate()
        self._open = True

    def setup(self, op: OperatingPoint) -> None:
        n = op.q.size
        f = self.fmu
        f.setupExperiment(startTime=0.0)
        starts = {f"q0[{k + 1}]": op.q[k] for k in range(n)}
        starts.update({f"qd0[{k + 1}]": op.qd[k] for k in range(n)})
        names = [s for s in starts if s in self.vr]
        if names:
            f.setReal([self.vr[s] for s in names], [float(starts[s]) for s in names])
        f.enterInitializationMode()
        f.exitInitializationMode()
        while f.newDiscreteStates()[0]:
            pass
        f.enterContinuousTimeMode()
        value = {f"q[{k + 1}]": op.q[k] for k in range(n)}
        value.update({f"qd[{k + 1}]": op.qd[k] for k in range(n)})
        x = (ctypes.c_double * self.nx)(*[float(value[s]) for s in self.states])
        f.setContinuousStates(x, self.nx)
        f.setReal([self.vr[f"tau[{k + 1}]"] for k in range(n)], [float(t) for t in op.tau])

    def derivatives(self) -> np.ndarray:
        dx = (ctypes.c_double * self.nx)()
        self.fmu.getDerivatives(dx, self.nx)
        return np.array(dx[:])

    def close(self) -> None:
        if self._open:
            import shutil

            self._open = False
            try:
                self.fmu.terminate()
            finally:
                self.fmu.freeInstance()
                shutil.rmtree(self._dir, ignore_errors=True)


def linearize_fmu(fmu_path: str | Path, op: OperatingPoint, *,
                  robot: Robot | None = None) -> ct.StateSpace:
    """A, B at `op` from the FMU's model-exchange directional derivatives
    (fmi2GetDirectionalDerivative of the state derivatives with respect to the states and
    tau), as a StateSpace with states/outputs q[i], qd[i] and inputs tau[i].

    With `robot`, the FMU's derivatives at `op` are first checked against the core, so an
    FMU of another robot is an error rather than a silently wrong plant."""
    n = op.q.size
    me = _FmuME(fmu_path)
    try:
        expect = state_names(n)
        if sorted(me.states) != sorted(expect):
            raise ValueError(f"{fmu_path}: FMU states {me.states} are not {expect}")
        me.setup(op)
        perm = [me.states.index(s) for s in expect]          # our order -> FMU order
        dx = me.derivatives()[perm]
        if robot is not None:
            qdd = robot.forward_dynamics(op.q, op.qd, op.tau)
            scale = max(1.0, float(np.max(np.abs(qdd))))
            if np.max(np.abs(dx[n:] - qdd)) > 1e-8 * scale:
                raise ValueError(
                    f"{fmu_path}: the FMU's accelerations at the operating point differ from "
                    f"robot '{robot.name}' (max {np.max(np.abs(dx[n:] - qdd)):.3g}); "
                    "is it an FMU of another robot?"
                )
        unknown = [me.vr[me.ders[i]] for i in perm]
        known = [me.vr[s] for s in expect] + [me.vr[f"tau[{k + 1}]"] for k in range(n)]
        J = np.zeros((2 * n, 3 * n))
        for j, vr in enumerate(known):
            J[:, j] = me.fmu.getDirectionalDerivative(unknown, [vr], [1.0])
    finally:
        me.close()
    return _plant_ss(J[:, :2 * n], J[:, 2 * n:], "plant_fmu")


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


# ====================================================================== 2. per-joint loop
@dataclass
class JointLoop:
    """One joint's computed-torque loop; see `joint_loop`. Frequencies in rad/s, margins
    as ratios (gain) and degrees (phase); None where a quantity does not exist, with the
    reason in `flags`."""

    kp: float
    kv: float
    alpha: float
    ts: float | None
    delay: int
    loop: ct.StateSpace          # alpha * L, broken at the plant input (u -> v)
    closed: ct.StateSpace        # q_d -> [q, e] with qd_d = qdd_d = 0
    poles: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray
    stable: bool
    gain_margin: float | None = None         # upper, of alpha * L (inf if none)
    gain_margin_lower: float | None = None   # largest tolerable gain reduction (0 if none)
    phase_margin: float | None = None        # degrees
    w_phase_crossover: float | None = None   # where the gain margin is read
    w_gain_crossover: float | None = None    # where the phase margin is read
    alpha_max: float | None = None           # largest tolerable mass over-estimate
    alpha_min: float | None = None           # smallest tolerable mass under-estimate
    bandwidth: float | None = None           # -3 dB of q/q_d
    flags: list[str] = field(default_factory=list)

    @property
    def discrete(self) -> bool:
        return self.ts is not None

    def dominant(self) -> tuple[float, float]:
        """(omega_n, zeta) of the two slowest poles read as s^2 + 2 zeta omega_n s + omega_n^2
        (eq. 4.20); sampled poles mapped by s = ln(z) / Ts."""
        if self.discrete:
            with np.errstate(divide="ignore"):
                s = np.log(self.poles.astype(complex)) / self.ts
        else:
            s = self.poles.astype(complex)
        s = s[np.argsort(-s.real)][:2]
        c0 = float(np.real(s[0] * s[1]))
        c1 = float(-np.real(s[0] + s[1]))
        if c0 <= 0.0:
            return math.nan, math.nan
        wn = math.sqrt(c0)
        return wn, c1 / (2.0 * wn)

    def summary(self) -> dict[str, Any]:
        def num(x: float | None) -> float | str | None:
            if x is None:
                return None
            return "inf" if math.isinf(x) else float(x)

        order = np.argsort(-np.abs(self.poles)) if self.discrete else np.argsort(
            -self.poles.real)
        wn, zeta = self.dominant()
        return {
            "kp": self.kp, "kv": self.kv, "alpha": self.alpha, "ts": self.ts,
            "delay": self.delay, "stable": self.stable,
            "dominant_wn": num(wn), "dominant_zeta": num(zeta),
            "poles": [[float(p.real), float(p.imag)] for p in self.poles[order]],
            "natural_frequency": [num(w) for w in self.wn[order]],
            "damping": [num(z) for z in self.zeta[order]],
            "gain_margin": num(self.gain_margin),
            "gain_margin_lower": num(self.gain_margin_lower),
            "phase_margin_deg": num(self.phase_margin),
            "w_phase_crossover": num(self.w_phase_crossover),
            "w_gain_crossover": num(self.w_gain_crossover),
            "alpha_max": num(self.alpha_max),
            "alpha_min": num(self.alpha_min),
            "bandwidth": num(self.bandwidth),
            "flags": list(self.flags),
        }


def _loop_matrices(kp: float, kv: float, ts: float | None, delay: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the unit-gain loop L: u -> v = kp q + kv qd through the double
    integrator q'' = u (eq. 4.10), ZOH-sampled and delayed by z^-delay when ts is given."""
    Ac = np.array([[0.0, 1.0], [0.0, 0.0]])
    Bc = np.array([[0.0], [1.0]])
    Ck = np.array([[kp, kv]])
    if ts is None:
        return Ac, Bc, Ck
    # exact ZOH of the double integrator
    Ad = np.array([[1.0, ts], [0.0, 1.0]])
    Bd = np.array([[0.5 * ts * ts], [ts]])
    if delay == 0:
        return Ad, Bd, Ck
    m = 2 + delay
    A = np.zeros((m, m))
    A[:2, :2] = Ad
    A[:2, 2 + delay - 1:] = Bd          # the plant sees the oldest stored input
    for i in range(1, delay):
        A[2 + i, 2 + i - 1] = 1.0       # shift register of past inputs
    B = np.zeros((m, 1))
    B[2, 0] = 1.0
    C = np.zeros((1, m))
    C[0, :2] = Ck[0]
    return A, B, C


def _freq_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, x: np.ndarray) -> np.ndarray:
    """C (x I - A)^-1 B for each complex x (SISO)."""
    k = A.shape[0]
    M = x[:, None, None] * np.eye(k)[None] - A[None]
    sol = np.linalg.solve(M, np.broadcast_to(B, (x.size, k, 1)))
    return (C[None] @ sol)[:, 0, 0]


def _is_stable(A: np.ndarray, discrete: bool) -> bool:
    eig = np.linalg.eigvals(A)
    return bool(np.all(np.abs(eig) < 1.0)) if discrete else bool(np.all(eig.real < 0.0))


def _refine(fun: Callable[[float], float], grid: np.ndarray, values: np.ndarray) -> list[float]:
    roots = []
    for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0):
        roots.append(scipy.optimize.brentq(fun, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14))
    roots.extend(float(grid[i]) for i in np.flatnonzero(values == 0.0))
    return roots


def joint_loop(kp: float, kv: float, *, alpha: float = 1.0, ts: float | None = None,
               delay: int = 0) -> JointLoop:
    """Analyse one joint of the CTC loop: plant q'' = alpha u (exact-structure model scaled
    by alpha, notes section 3), outer loop u = K_p e + K_v e' (eq. 4.12 with e = q_d - q),
    sampled with a zero-order hold at `ts` and a computational delay of `delay` samples
    when `ts` is given.

    Gain margins come from the frequencies where the loop's phase crosses -180 deg
    (k = -1/L there); each reported margin is confirmed by the closed-loop eigenvalues just
    inside and just outside it. alpha_max is the upper gain margin of the loop at alpha = 1."""
    for what, v in (("kp", kp), ("kv", kv), ("alpha", alpha)):
        if not np.isfinite(v):
            raise ValueError(f"{what} must be finite, got {v}")
    if alpha <= 0.0:
        raise ValueError(f"alpha (the controller's mass factor) must be > 0, got {alpha}")
    if ts is not None and (not np.isfinite(ts) or ts <= 0.0):
        raise ValueError(f"ts (sample time) must be finite and > 0, got {ts}")
    if int(delay) != delay or delay < 0:
        raise ValueError(f"delay must be a whole number of samples >= 0, got {delay}")
    delay = int(delay)
    if ts is None and delay:
        raise ValueError("a computational delay needs a sample time ts")
    kp, kv, alpha = float(kp), float(kv), float(alpha)
    A, B, C = _loop_matrices(kp, kv, ts, delay)
    discrete = ts is not None
    dt = ts if discrete else 0
    loop = ct.ss(A, B, alpha * C, 0.0, dt, inputs=["u"], outputs=["v"], name="alpha_L")
    # closed loop from q_d: u = alpha (kp (q_d - q) - kv qd); outputs q and e = q_d - q
    Acl = A - alpha * B @ C
    Bcl = alpha * kp * B
    Ccl = np.zeros((2, A.shape[0]))
    Ccl[0, 0] = 1.0
    Ccl[1, 0] = -1.0
    closed = ct.ss(Acl, Bcl, Ccl, np.array([[0.0], [1.0]]), dt, inputs=["q_d"],
                   outputs=["q", "e"], name="ctc_joint")
    poles = np.linalg.eigvals(Acl)
    if discrete:
        with np.errstate(divide="ignore"):
            s = np.log(poles.astype(complex)) / ts
        wn = np.abs(s)
        zeta = np.where(np.isfinite(wn) & (wn > 0), -s.real / np.where(wn > 0, wn, 1.0), 1.0)
    else:
        wn = np.abs(poles)
        zeta = np.where(wn > 0, -poles.real / np.where(wn > 0, wn, 1.0), 1.0)
    stable = _is_stable(Acl, discrete)
    res = JointLoop(kp, kv, alpha, ts, delay, loop, closed, poles, wn, zeta, stable)
    if not stable:
        res.flags.append(
            f"UNSTABLE closed loop (kp={kp}, kv={kv}, alpha={alpha}): poles "
            f"{np.round(poles, 6).tolist()}; margins, alpha_max and bandwidth are not defined"
        )
        return res

    # frequency grid: from well below the loop's corner to Nyquist (or far above it)
    w_corner = max(math.sqrt(abs(kp)), abs(kv), 1e-3)
    w_hi = math.pi / ts if discrete else 1e4 * w_corner
    w = np.geomspace(1e-4 * w_corner, w_hi, 20000)
    if discrete:
        w[-1] = math.pi / ts

    def L_at(wv: np.ndarray) -> np.ndarray:
        x = np.exp(1j * wv * ts) if discrete else 1j * wv
        return _freq_response(A, B, C, x)            # unit-gain loop; alpha applied below

    Lw = L_at(w)
    # gain margins: -1/L real and positive where Im L = 0 and Re L < 0
    crit: list[tuple[float, float]] = []
    for wc in _refine(lambda v: float(L_at(np.array([v]))[0].imag), w, Lw.imag):
        val = L_at(np.array([wc]))[0]
        if val.real < 0.0:
            crit.append((-1.0 / val.real, wc))
    if discrete:
        val = L_at(np.array([math.pi / ts]))[0]
        if val.real < 0.0:
            crit.append((-1.0 / val.real, math.pi / ts))
    # critical mass factors k (alpha at which the loop k L is marginal)
    above = sorted((k, wc) for k, wc in crit if k > alpha)
    below = sorted(((k, wc) for k, wc in crit if k < alpha), reverse=True)

    def check(k: float, up: bool) -> bool:
        inside = _is_stable(A - k * (1 - _MARGIN_CHECK if up else 1 + _MARGIN_CHECK) * B @ C,
                            discrete)
        outside = _is_stable(A - k * (1 + _MARGIN_CHECK if up else 1 - _MARGIN_CHECK) * B @ C,
                             discrete)
        return inside and not outside

    # the margin is the first critical factor where the stability really changes
    res.gain_margin = math.inf
    for k, wc in above:
        if check(k, up=True):
            res.gain_margin = k / alpha
            res.alpha_max = k
            res.w_phase_crossover = wc
            break
    else:
        res.alpha_max = math.inf
    res.gain_margin_lower = 0.0
    res.alpha_min = 0.0
    for k, _wc in below:
        if check(k, up=False):
            res.gain_margin_lower = k / alpha
            res.alpha_min = k
            break
    if math.isinf(res.gain_margin):
        res.flags.append("no phase crossover: the gain margin is infinite")

    # phase margin: where |alpha L| = 1
    mag = np.log(np.abs(alpha * Lw))
    pms = []
    for wc in _refine(lambda v: float(np.log(abs(alpha * L_at(np.array([v]))[0]))), w, mag):
        ph = math.degrees(np.angle(-L_at(np.array([wc]))[0]))   # 180 deg + arg L, wrapped
        pms.append((ph, wc))
    if pms:
        res.phase_margin, res.w_gain_crossover = min(pms, key=lambda p: abs(p[0]))
    else:
        res.flags.append("no gain crossover below the Nyquist frequency: no phase margin")

    # bandwidth of q/q_d: first frequency where |T| falls to |T(0)| / sqrt(2)
    def T_at(wv: np.ndarray) -> np.ndarray:
        x = np.exp(1j * wv * ts) if discrete else 1j * wv
        return _freq_response(Acl, Bcl, Ccl[:1], x)

    t0 = abs(_freq_response(Acl, Bcl, Ccl[:1], np.array([1.0 if discrete else 0.0]))[0])
    gap = np.abs(T_at(w)) - t0 / math.sqrt(2.0)
    idx = np.flatnonzero((gap[:-1] > 0) & (gap[1:] <= 0))
    if idx.size:
        i = idx[0]
        res.bandwidth = scipy.optimize.brentq(
            lambda v: abs(T_at(np.array([v]))[0]) - t0 / math.sqrt(2.0), w[i], w[i + 1],
            xtol=1e-12)
    else:
        res.flags.append("|q/q_d| stays above -3 dB up to the Nyquist frequency")
    if res.phase_margin is not None and res.phase_margin < 30.0:
        res.flags.append(f"small phase margin ({res.phase_margin:.1f} deg)")
    return res


def alpha_locus(kp: float, kv: float, alphas: Sequence[float], *, ts: float | None = None,
                delay: int = 0) -> np.ndarray:
    """Closed-loop poles of the joint loop for each mass factor (root locus over alpha)."""
    A, B, C = _loop_matrices(float(kp), float(kv), ts, int(delay))
    return np.array([np.linalg.eigvals(A - a * B @ C) for a in alphas])


# ====================================================================== 4. simulation oracle
class _CorePlant:
    """The core's forward dynamics under a held torque, RK4 with `substeps` per step."""

    def __init__(self, robot: Robot, substeps: int = 10) -> None:
        self.robot = robot
        self.n = robot.dof
        self.sub = substeps
        self.q = np.zeros(self.n)
        self.qd = np.zeros(self.n)

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        self.q[:] = q0
        self.qd[:] = qd0

    def step(self, tau: np.ndarray, h: float) -> None:
        fd = self.robot.forward_dynamics
        dt = h / self.sub
        q, v = self.q, self.qd
        for _ in range(self.sub):
            a1 = fd(q, v, tau)
            a2 = fd(q + 0.5 * dt * v, v + 0.5 * dt * a1, tau)
            v2 = v + 0.5 * dt * a1
            a3 = fd(q + 0.5 * dt * v2, v + 0.5 * dt * a2, tau)
            v3 = v + 0.5 * dt * a2
            a4 = fd(q + dt * v3, v + dt * a3, tau)
            v4 = v + dt * a3
            q = q + dt / 6.0 * (v + 2 * v2 + 2 * v3 + v4)
            v = v + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        self.q[:] = q
        self.qd[:] = v

    def close(self) -> None:
        pass


class _FmuPlant:
    """The plant FMU in co-simulation (fmpy FMU2Slave), preallocated ctypes buffers."""

    def __init__(self, path: str | Path, n: int) -> None:
        import fmpy
        from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference

        self.md = fmpy.read_model_description(str(path))
        if self.md.coSimulation is None:
            raise ValueError(f"{path}: the FMU does not support co-simulation")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.n = n
        self._dir = fmpy.extract(str(path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName="soacosim_analysis")
        self.fmu.instantiate()
        self._vr_tau = (fmi2ValueReference * n)(*[self.vr[f"tau[{k}]"] for k in range(1, n + 1)])
        out = [self.vr[f"q[{k}]"] for k in range(1, n + 1)]
        out += [self.vr[f"qd[{k}]"] for k in range(1, n + 1)]
        self._vr_out = (fmi2ValueReference * (2 * n))(*out)
        self._tau = (fmi2Real * n)()
        self._out = (fmi2Real * (2 * n))()
        self._out_np = np.ctypeslib.as_array(self._out)
        self._tau_np = np.ctypeslib.as_array(self._tau)
        self.q = self._out_np[:n]
        self.qd = self._out_np[n:]
        self.t = 0.0
        self._open = True

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        f = self.fmu
        f.setupExperiment(startTime=0.0)
        names = [f"q0[{k}]" for k in range(1, self.n + 1)] + [
            f"qd0[{k}]" for k in range(1, self.n + 1)]
        f.setReal([self.vr[s] for s in names], [float(v) for v in np.concatenate([q0, qd0])])
        f.enterInitializationMode()
        f.exitInitializationMode()
        self.t = 0.0
        f.fmi2GetReal(f.component, self._vr_out, 2 * self.n, self._out)
        if not (np.allclose(self.q, q0, atol=1e-12) and np.allclose(self.qd, qd0, atol=1e-12)):
            raise RuntimeError("the FMU did not start at the requested q0, qd0")

    def step(self, tau: np.ndarray, h: float) -> None:
        f = self.fmu
        self._tau_np[:] = tau
        f.fmi2SetReal(f.component, self._vr_tau, self.n, self._tau)
        f.fmi2DoStep(f.component, self.t, h, 1)
        self.t += h
        f.fmi2GetReal(f.component, self._vr_out, 2 * self.n, self._out)

    def close(self) -> None:
        if self._open:
            import shutil

            self._open = False
            try:
                self.fmu.terminate()
            finally:
                self.fmu.freeInstance()
                shutil.rmtree(self._dir, ignore_errors=True)


@dataclass
class CtcRun:
    """A fixed-step sampled CTC run: samples at t_k = k ts (q, qd at t_k; tau held on
    [t_k, t_k+1))."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray           # applied (after the limits)
    saturated: np.ndarray     # (steps, n) bool: commanded torque beyond the limit
    first_saturation: tuple[float, int] | None   # (time, 1-based joint)


def simulate_ctc(plant: Robot | str | Path, model: Robot, *, kp: Any, kv: Any, ts: float,
                 q0: Any, q_d: Any, duration: float, delay: int = 0, tau_before: Any = None,
                 torque_limits: Any = None, robot: Robot | None = None) -> CtcRun:
    """Run the sampled CTC loop (constant reference q_d, qd_d = qdd_d = 0) from rest at q0:
    at t_k read q, qd, compute eq. 4.13 with `model`, apply it `delay` samples later
    (zero-order hold), step the plant by ts. `plant` is an FMU path (FMU2Slave, the
    co-simulation) or a Robot (core forward dynamics, RK4). `tau_before` fills the delay
    line (default: the plant's gravity torque at q0, the torque that held it there).
    Commanded torques beyond `torque_limits` (default: the plant's) are clipped and flagged."""
    true_robot = plant if isinstance(plant, Robot) else robot
    if true_robot is None:
        raise ValueError("simulate_ctc with an FMU needs `robot` (the plant's model, for its "
                         "torque limits and holding torque)")
    n = model.dof
    kp = _gain(kp, n, "kp")
    kv = _gain(kv, n, "kv")
    q0 = _vector(q0, n, "q0")
    q_d = _vector(q_d, n, "q_d")
    if not np.isfinite(ts) or ts <= 0:
        raise ValueError(f"ts must be finite and > 0, got {ts}")
    steps = int(round(duration / ts))
    lim = true_robot.joint_limits.torque if torque_limits is None else _vector(
        torque_limits, n, "torque_limits")
    tau_before = true_robot.gravity_torques(q0) if tau_before is None else _vector(
        tau_before, n, "tau_before")
    p: _CorePlant | _FmuPlant = (
        _CorePlant(plant) if isinstance(plant, Robot) else _FmuPlant(plant, n))
    Q = np.zeros((steps + 1, n))
    QD = np.zeros((steps + 1, n))
    TAU = np.zeros((steps, n))
    SAT = np.zeros((steps, n), dtype=bool)
    line = np.tile(tau_before, (delay + 1, 1))     # ring buffer of commanded torques
    u = np.zeros(n)
    cmd = np.zeros(n)
    try:
        p.reset(q0, np.zeros(n))
        Q[0], QD[0] = p.q, p.qd
        for k in range(steps):
            np.subtract(q_d, p.q, out=u)
            u *= kp
            u -= kv * p.qd
            model.inverse_dynamics(p.q, p.qd, u, None, cmd)
            line[k % (delay + 1)] = cmd
            applied = line[(k + 1) % (delay + 1)] if delay else cmd
            SAT[k] = np.abs(applied) > lim
            np.clip(applied, -lim, lim, out=TAU[k])
            p.step(TAU[k], ts)
            Q[k + 1], QD[k + 1] = p.q, p.qd
    finally:
        p.close()
    hit = np.argwhere(SAT)
    first = (float(hit[0, 0] * ts), int(hit[0, 1]) + 1) if hit.size else None
    return CtcRun(np.arange(steps + 1) * ts, Q, QD, TAU, SAT, first)


def simulate_ctc_master(fmu_path: str | Path, robot: Robot, model: Robot, *, kp: Any, kv: Any,
                        ts: float, q0: Any, q_d: Any, duration: float) -> CtcRun:
    """The same run through the project's co-simulation master (cosim.master): a constant
    reference block, the plant FMU block, PDOuterLoop -> InverseDynamicsInnerLoop ->
    TorqueLimit. The master is Gauss-Seidel (the controller sees the plant's outputs of the
    same instant), so this is the delay-0 loop of `simulate_ctc`."""
    import controllers as ctl

    from .diagram import Diagram
    from .fmu_block import FMUBlock
    from .master import simulate

    n = robot.dof
    q0 = _vector(q0, n, "q0")
    q_d = _vector(q_d, n, "q_d")
    traj = ctl.JointSines(np.zeros(n), np.zeros(n), 0.0, q_d, name="traj")   # constant q_d
    plant = FMUBlock(fmu_path, name="plant", inputs=("tau",),
                     parameters={"q0": q0, "qd0": np.zeros(n)})
    outer = ctl.PDOuterLoop(_gain(kp, n, "kp"), _gain(kv, n, "kv"), name="outer")
    inner = ctl.InverseDynamicsInnerLoop(model, name="inner")
    limit = ctl.TorqueLimit.for_robot(robot)
    d = Diagram()
    d.add(traj, plant, outer, inner, limit)
    for sig in ("q_d", "qd_d", "qdd_d"):
        d.connect(f"traj.{sig}", f"outer.{sig}")
    d.connect("plant.q", "outer.q", "inner.q")
    d.connect("plant.qd", "outer.qd", "inner.qd")
    d.connect("outer.u", "inner.u")
    d.connect("inner.tau", "limit.tau_in")
    d.connect("limit.tau", "plant.tau")
    try:
        res = simulate(d, duration, ts, progress=False)
    finally:
        plant.close()
    cmd = res["inner.tau"][:-1]
    sat = np.abs(cmd) > robot.joint_limits.torque
    hit = np.argwhere(sat)
    first = (float(hit[0, 0] * ts), int(hit[0, 1]) + 1) if hit.size else None
    return CtcRun(res.time, res["plant.q"], res["plant.qd"], res["limit.tau"][:-1], sat, first)


def holding_reference(plant_robot: Robot, model: Robot, q0: Any, kp: Any) -> np.ndarray:
    """The reference q_d at which the CTC law of `model` holds the plant at rest at q0:
    M_hat K_p (q_d - q0) + g_hat = g, i.e. q_d = q0 + K_p^-1 M_hat^-1 (g - g_hat). The offset is
    the steady error that the gravity mismatch (a constant disturbance) leaves."""
    n = model.dof
    q0 = _vector(q0, n, "q0")
    kp = _gain(kp, n, "kp")
    dg = plant_robot.gravity_torques(q0) - model.gravity_torques(q0)
    u = np.linalg.solve(model.mass_matrix(q0), dg)      # the K_p e that the law must supply
    bad = np.flatnonzero((kp == 0.0) & (np.abs(u) > 1e-12 * max(1.0, np.max(np.abs(u)))))
    if bad.size:
        raise ValueError(f"kp[{bad[0] + 1}] = 0: no reference holds the mismatched model's "
                         "loop at rest there")
    return q0 + np.divide(u, kp, out=np.zeros(n), where=kp != 0.0)


@dataclass
class StepComparison:
    """Simulated and predicted error of a small reference step. Errors are deviations from
    the error at t = 0 minus the step, so that a settled start compares the step response
    alone; `rel_error` = max |sim - prediction| / max |prediction| over the span before the
    first saturation."""

    start: str
    alpha: float | None
    t: np.ndarray
    e_sim: np.ndarray
    e_pred: np.ndarray          # exact linear prediction of the sampled loop
    e_cont: np.ndarray          # the same linearisation, continuous controller
    e_joint: np.ndarray | None  # textbook per-joint ODE (alpha models only)
    run: CtcRun
    peak: float
    max_error: float
    rel_error: float
    rel_error_cont: float
    rel_error_joint: float | None
    valid_until: float
    flags: list[str]

    def summary(self) -> dict[str, Any]:
        return {
            "start": self.start, "alpha": self.alpha, "peak_error": self.peak,
            "max_deviation": self.max_error, "relative_deviation": self.rel_error,
            "relative_deviation_continuous_prediction": self.rel_error_cont,
            "relative_deviation_per_joint_ode": self.rel_error_joint,
            "saturated": self.run.first_saturation is not None,
            "first_saturation": None if self.run.first_saturation is None else {
                "t": self.run.first_saturation[0], "joint": self.run.first_saturation[1]},
            "prediction_valid_until": self.valid_until, "flags": list(self.flags),
        }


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


def step_prediction(plant: Robot | str | Path, model: Robot, *, kp: Any, kv: Any,
                    ts: float = 1e-3, delay: int = 0, q0: Any = None, step: Any = 0.01,
                    duration: float = 1.5, start: str = "settled",
                    robot: Robot | None = None, alpha: float | None = None,
                    torque_limits: Any = None, through: str = "loop") -> StepComparison:
    """A small reference step run through the sampled loop beside its linear prediction.

    start='hold': the plant rests at q0 held by its own gravity torque and the controller
    is switched on with q_d = q0 + step; with a mismatched model the gravity error
    g - g_hat acts as a constant disturbance, and the prediction includes it (the affine
    term f0) and the mismatch's gravity stiffness (in A_cl). The droop it causes is not
    small for a light model, so the quadratic remainder grows with it.
    start='settled': the plant rests at q0 in equilibrium with the mismatched controller
    (q_d0 = `holding_reference`), and q_d steps from q_d0 to q_d0 + step: the prediction is
    then exact to first order in the step.

    The prediction linearises the closed loop once about (q0, at rest) and the new
    reference: the plant by `linearize_fmu` (FMU path) or `linearize_core`, the law by
    `linearize_law`; the plant part is discretised exactly with a ZOH, the law is static,
    the delay line is the same as the simulation's.

    through='loop': `simulate_ctc` (own fixed-step loop over the FMU or the core, any
    delay); through='master': `simulate_ctc_master` (the co-simulation master; FMU only,
    delay 0, the plant's own torque limits)."""
    true_robot = plant if isinstance(plant, Robot) else robot
    if true_robot is None:
        raise ValueError("step_prediction with an FMU needs `robot`")
    n = model.dof
    kp_v = _gain(kp, n, "kp")
    kv_v = _gain(kv, n, "kv")
    op0 = operating_point(true_robot, q0)
    q0 = op0.q
    if start == "hold":
        r0 = q0.copy()
    elif start == "settled":
        r0 = holding_reference(true_robot, model, q0, kp_v)
    else:
        raise ValueError(f"start must be 'hold' or 'settled', got {start!r}")
    ref = r0 + _vector(step, n, "step")
    lim = true_robot.joint_limits.position
    for k in range(n):
        if not lim[k, 0] <= ref[k] <= lim[k, 1]:
            raise ValueError(f"the stepped reference q_d[{k + 1}] = {ref[k]:.6g} is outside "
                             f"the joint range [{lim[k, 0]:.6g}, {lim[k, 1]:.6g}]")
    tau_hold = true_robot.gravity_torques(q0)
    if through == "master":
        if isinstance(plant, Robot) or delay != 0 or torque_limits is not None:
            raise ValueError("through='master' needs an FMU plant, delay=0 (the master is "
                             "Gauss-Seidel) and the plant's own torque limits")
        run = simulate_ctc_master(plant, true_robot, model, kp=kp_v, kv=kv_v, ts=ts, q0=q0,
                                  q_d=ref, duration=duration)
    elif through == "loop":
        run = simulate_ctc(plant, model, kp=kp_v, kv=kv_v, ts=ts, q0=q0, q_d=ref,
                           duration=duration, delay=delay, tau_before=tau_hold,
                           robot=true_robot, torque_limits=torque_limits)
    else:
        raise ValueError(f"through must be 'loop' or 'master', got {through!r}")
    steps = run.t.size - 1

    law = linearize_law(model, q0, np.zeros(n), ref, kp_v, kv_v)
    op = OperatingPoint(q0, np.zeros(n), law.tau0)
    lin = linearize_core(true_robot, op) if isinstance(plant, Robot) else linearize_fmu(
        plant, op, robot=true_robot)
    A, B = lin.A, lin.B
    f0 = np.concatenate([np.zeros(n), true_robot.forward_dynamics(q0, np.zeros(n), law.tau0)])
    Ad, Bd, cd = _affine_zoh(A, B, f0, ts)
    dx = np.zeros(2 * n)
    line = np.tile(tau_hold - law.tau0, (delay + 1, 1))
    X = np.zeros((steps + 1, 2 * n))
    for k in range(steps):
        line[k % (delay + 1)] = law.Kx @ dx
        dx = Ad @ dx + Bd @ line[(k + 1) % (delay + 1)] + cd
        X[k + 1] = dx
    # the continuous controller: the same affine linearisation, closed in continuous time
    Acl = A + B @ law.Kx
    Phi, _, c_cl = _affine_zoh(Acl, np.zeros((2 * n, 1)), f0, ts)
    Xc = np.zeros_like(X)
    for k in range(steps):
        Xc[k + 1] = Phi @ Xc[k] + c_cl

    e0 = r0 - q0                            # error before the step (0 for 'hold')
    e_sim = (ref - run.q) - e0
    e_pred = (ref - (q0 + X[:, :n])) - e0
    e_cont = (ref - (q0 + Xc[:, :n])) - e0
    e_joint = None
    if alpha is not None:
        # eq. 4.14 with alpha: e'' + alpha kv e' + alpha kp e = (1 - alpha) M^-1 g (constant)
        e_joint = np.zeros_like(e_sim)
        if start == "hold":
            d = (1.0 - alpha) * np.linalg.solve(true_robot.mass_matrix(q0), tau_hold)
        else:
            d = np.zeros(n)
        for j in range(n):
            Aj = np.array([[0.0, 1.0], [-alpha * kp_v[j], -alpha * kv_v[j]]])
            Pj, _, cj = _affine_zoh(Aj, np.zeros((2, 1)), np.array([0.0, d[j]]), ts)
            z = np.array([ref[j] - r0[j], 0.0])
            for k in range(steps + 1):
                e_joint[k, j] = z[0]
                z = Pj @ z + cj
    valid = steps + 1 if run.first_saturation is None else int(
        round(run.first_saturation[0] / ts)) + 1
    flags = []
    if run.first_saturation is not None:
        t_s, j_s = run.first_saturation
        flags.append(f"torque saturation at joint {j_s} from t = {t_s:.4f} s: the linear "
                     "prediction does not hold after it")
    span = slice(0, max(valid, 1))
    peak = float(np.max(np.abs(e_pred[span])))
    err = float(np.max(np.abs(e_sim[span] - e_pred[span])))

    def rel(e: np.ndarray) -> float:
        return float(np.max(np.abs(e_sim[span] - e[span])) / peak) if peak > 0 else math.inf

    return StepComparison(
        start, alpha, run.t, e_sim, e_pred, e_cont, e_joint, run, peak, err,
        rel(e_pred), rel(e_cont), None if e_joint is None else rel(e_joint),
        float(run.t[valid - 1]), flags)


# ====================================================================== report, figures, CLI
DEFAULTS = {"kp": 100.0, "kv": 20.0, "ts": 1e-3, "delay": 1, "alpha": 1.0, "step": 0.01,
            "duration": 1.5}


def _json_num(x: Any) -> Any:
    """JSON has no inf/NaN: write them as strings rather than non-standard tokens."""
    if isinstance(x, dict):
        return {k: _json_num(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_num(v) for v in x]
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def default_fmu_path() -> Path | None:
    """The plant FMU of the `fmu` package, or None when it cannot be built here."""
    try:
        import fmu

        return Path(fmu.default_fmu())
    except Exception:   # noqa: BLE001 - any failure means: fall back to the core
        return None


def analyze(robot: Robot, *, kp: Any = 100.0, kv: Any = 20.0, ts: float = 1e-3,
            delay: int = 1, alpha: float = 1.0, q: Any = None, fmu_path: str | Path | None = None,
            step: float = 0.01, duration: float = 1.5, out_dir: str | Path | None = None,
            notes: Sequence[str] = ()) -> dict[str, Any]:
    """Everything `soacosim analyze` reports, as a JSON-ready dict; with `out_dir`, also
    writes analysis.json and the figures there. `fmu_path` None: the core is the plant (for
    the linearisation and the step run), flagged in the result."""
    n = robot.dof
    kp_v = _gain(kp, n, "kp")
    kv_v = _gain(kv, n, "kv")
    if not np.isfinite(alpha) or alpha <= 0.0:
        raise ValueError(f"alpha (mass factor) must be finite and > 0, got {alpha}")
    op = operating_point(robot, q)
    model = robot.scaled(alpha)
    flags: list[str] = list(notes)
    joints = []
    loops = []
    for j in range(n):
        sampled = joint_loop(kp_v[j], kv_v[j], alpha=alpha, ts=ts, delay=delay)
        nominal = joint_loop(kp_v[j], kv_v[j], alpha=1.0, ts=ts, delay=delay)
        cont = joint_loop(kp_v[j], kv_v[j], alpha=alpha)
        loops.append(sampled)
        entry = {"joint": j + 1, "name": robot.joint_names[j], "sampled": sampled.summary(),
                 "continuous": cont.summary(), "alpha_max": nominal.alpha_max,
                 "alpha_min": nominal.alpha_min}
        entry = _json_num(entry)
        joints.append(entry)
        for f in sampled.flags:
            flags.append(f"joint {j + 1}: {f}")
        if nominal.stable and nominal.alpha_max is not None and alpha >= nominal.alpha_max:
            flags.append(f"joint {j + 1}: UNSTABLE: alpha = {alpha} >= alpha_max = "
                         f"{nominal.alpha_max:.4g}")

    plant_source = "fmu" if fmu_path is not None else "core central differences"
    if fmu_path is None:
        flags.append("no plant FMU: the linearisation and the step run use the core")
        lin = linearize_core(robot, op)
        fmu_check = None
    else:
        lin = linearize_fmu(fmu_path, op, robot=robot)
        ref = linearize_core(robot, op)
        fmu_check = {
            "A_max_rel_diff": float(np.max(np.abs(lin.A - ref.A)) / np.max(np.abs(ref.A))),
            "B_max_rel_diff": float(np.max(np.abs(lin.B - ref.B)) / np.max(np.abs(ref.B))),
        }
    # the mismatched loop rests at op only with the reference that holds it there
    mimo = mimo_closed_loop(lin, model, op, kp_v, kv_v,
                            q_d=holding_reference(robot, model, op.q, kp_v))
    exact = mimo_closed_loop(lin, robot, op, kp_v, kv_v)
    if not mimo.stable:
        flags.append(f"UNSTABLE MIMO linearisation with alpha = {alpha}")
    z_mimo = sampled_mimo_eigenvalues(lin, mimo.law, ts, delay)
    sampled_stable = bool(np.max(np.abs(z_mimo)) < 1.0)
    if not sampled_stable:
        flags.append(f"UNSTABLE sampled MIMO linearisation (Ts = {ts}, delay {delay}, "
                     f"alpha = {alpha}): max |z| = {np.max(np.abs(z_mimo)):.6g}")
    expected = np.concatenate([np.roots([1.0, kv_v[j], kp_v[j]]) for j in range(n)])

    comparison = None
    if step > 0.0 and not all(jl.stable for jl in loops):
        flags.append("step run skipped: the sampled loop is unstable")
    elif step > 0.0:
        plant: Robot | Path = Path(fmu_path) if fmu_path is not None else robot
        comparison = step_prediction(plant, model, kp=kp_v, kv=kv_v, ts=ts, delay=delay,
                                     q0=op.q, step=step, duration=duration, start="settled",
                                     robot=robot, alpha=alpha)
        flags.extend(comparison.flags)

    def eig_list(e: np.ndarray) -> list[list[float]]:
        e = np.sort_complex(e)
        return [[float(v.real), float(v.imag)] for v in e]

    result: dict[str, Any] = {
        "robot": robot.name,
        "settings": {"kp": kp_v.tolist(), "kv": kv_v.tolist(), "ts": ts, "delay": delay,
                     "alpha": alpha, "step": step, "duration": duration},
        "operating_point": {"q": op.q.tolist(), "qd": op.qd.tolist(), "tau": op.tau.tolist()},
        "plant_linearization": plant_source,
        "fmu_vs_core": fmu_check,
        "joints": joints,
        # the robot's alpha_max is the smallest joint's; undefined if any loop is unstable
        "alpha_max": None if any(j["alpha_max"] is None for j in joints) else _json_num(
            min(math.inf if j["alpha_max"] == "inf" else float(j["alpha_max"])
                for j in joints)),
        "mimo": {
            "eigenvalues": eig_list(mimo.eigenvalues),
            "stable": mimo.stable,
            "law_linearization": mimo.law.method,
            "exact_model_eigenvalues": eig_list(exact.eigenvalues),
            "expected_exact": eig_list(expected),
            "sampled_eigenvalues_z": eig_list(z_mimo),
            "sampled_max_abs_z": float(np.max(np.abs(z_mimo))),
            "sampled_stable": sampled_stable,
        },
        "step": None if comparison is None else _json_num(comparison.summary()),
        "flags": flags,
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        result["figures"] = write_figures(out, kp_v, kv_v, ts, delay, alpha, loops, comparison)
        (out / "analysis.json").write_text(json.dumps(_json_num(result), indent=2) + "\n")
    return _json_num(result)


def write_figures(out: Path, kp: np.ndarray, kv: np.ndarray, ts: float, delay: int,
                  alpha: float, loops: list[JointLoop],
                  comparison: StepComparison | None) -> list[str]:
    """Root locus over alpha, Bode of alpha L, step responses, prediction vs simulation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    # joints with identical gains share one curve
    distinct = sorted({(float(kp[j]), float(kv[j])) for j in range(kp.size)})
    fig, (ax_z, ax_zoom, ax_s) = plt.subplots(1, 3, figsize=(15, 5))
    th = np.linspace(0, 2 * np.pi, 400)
    ax_z.plot(np.cos(th), np.sin(th), "k:", lw=0.8)
    for i, (kpj, kvj) in enumerate(distinct):
        color = f"C{i}"
        nominal = joint_loop(kpj, kvj, ts=ts, delay=delay)
        top = nominal.alpha_max if nominal.alpha_max and math.isfinite(nominal.alpha_max) else 10
        alphas = np.geomspace(1e-2, 1.5 * top, 600)
        P = alpha_locus(kpj, kvj, alphas, ts=ts, delay=delay)
        # the z-plane poles near z = 1 as s = ln(z) / Ts, where alpha ~ 1 lives
        with np.errstate(divide="ignore"):
            S = np.log(P.astype(complex)) / ts
        Pc = alpha_locus(kpj, kvj, alphas)
        for ax_, data in ((ax_z, P), (ax_zoom, S), (ax_s, Pc)):
            ax_.plot(data.real.ravel(), data.imag.ravel(), ".", ms=1.5, color=color,
                     label=f"kp={kpj:g}, kv={kvj:g}")
        for a, mk in ((1.0, "o"), (alpha, "s"), (top, "x")):
            pa = alpha_locus(kpj, kvj, [a], ts=ts, delay=delay)[0]
            with np.errstate(divide="ignore"):
                sa = np.log(pa.astype(complex)) / ts
            ax_z.plot(pa.real, pa.imag, mk, mfc="none", color="k", label=f"alpha={a:.3g}")
            ax_zoom.plot(sa.real, sa.imag, mk, mfc="none", color="k", label=f"alpha={a:.3g}")
    wlim = 4.0 * max(float(np.max(np.sqrt(np.abs(kp)))), float(np.max(np.abs(kv))), 1.0)
    ax_zoom.set(xlim=(-wlim, 0.2 * wlim), ylim=(-wlim, wlim))
    ax_zoom.axvline(0, color="k", lw=0.5)
    ax_z.set(title=f"sampled loop, Ts={ts:g} s, delay {delay}: poles over alpha",
             xlabel="Re z", ylabel="Im z", aspect="equal")
    ax_zoom.set(title="the same poles as s = ln(z)/Ts (near the origin)", xlabel="Re s",
                ylabel="Im s")
    ax_s.set(title="continuous loop: poles over alpha", xlabel="Re s", ylabel="Im s")
    for ax_ in (ax_z, ax_zoom, ax_s):
        handles, labels = ax_.get_legend_handles_labels()
        keep = {lab: h for h, lab in zip(handles, labels, strict=True)}
        ax_.legend(keep.values(), keep.keys(), fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "root_locus.png", dpi=110)
    plt.close(fig)
    written.append("root_locus.png")

    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for kpj, kvj in distinct:
        jl = joint_loop(kpj, kvj, alpha=alpha, ts=ts, delay=delay)
        w = np.geomspace(0.05 * max(math.sqrt(abs(kpj)), 1e-3), math.pi / ts, 800)
        A, B, C = _loop_matrices(kpj, kvj, ts, delay)
        L = alpha * _freq_response(A, B, C, np.exp(1j * w * ts))
        Lc = alpha * _freq_response(*_loop_matrices(kpj, kvj, None, 0), 1j * w)
        ax_m.semilogx(w, 20 * np.log10(np.abs(L)), label=f"sampled, kp={kpj:g}, kv={kvj:g}")
        ax_m.semilogx(w, 20 * np.log10(np.abs(Lc)), "--", label="continuous")
        ax_p.semilogx(w, np.degrees(np.unwrap(np.angle(L))), label="sampled")
        ax_p.semilogx(w, np.degrees(np.unwrap(np.angle(Lc))), "--", label="continuous")
        if jl.w_phase_crossover:
            ax_m.axvline(jl.w_phase_crossover, color="r", lw=0.6)
            ax_m.annotate(f"GM {jl.gain_margin:.3g}", (jl.w_phase_crossover, 0), fontsize=8)
        if jl.w_gain_crossover:
            ax_p.axvline(jl.w_gain_crossover, color="g", lw=0.6)
            ax_p.annotate(f"PM {jl.phase_margin:.1f} deg", (jl.w_gain_crossover, -180),
                          fontsize=8)
    ax_m.axhline(0, color="k", lw=0.5)
    ax_p.axhline(-180, color="k", lw=0.5)
    ax_m.set(ylabel="|alpha L| [dB]", title=f"loop at the plant input, alpha={alpha:g}")
    ax_p.set(ylabel="phase [deg]", xlabel="omega [rad/s]")
    ax_m.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "bode.png", dpi=110)
    plt.close(fig)
    written.append("bode.png")

    fig, ax = plt.subplots(figsize=(8, 5))
    t = np.arange(0, 1.0, ts)
    for kpj, kvj in distinct:
        for a in sorted({0.5, 1.0, 1.5, alpha}):
            jl = joint_loop(kpj, kvj, alpha=a, ts=ts, delay=delay)
            resp = ct.step_response(jl.closed, T=t)
            ax.plot(resp.time, resp.outputs[0, 0], label=f"alpha={a:g}, kp={kpj:g}, kv={kvj:g}")
    ax.set(xlabel="t [s]", ylabel="q / step", title="sampled loop: step of q_d")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "step.png", dpi=110)
    plt.close(fig)
    written.append("step.png")

    if comparison is not None:
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
        for j in range(comparison.e_sim.shape[1]):
            line, = ax1.plot(comparison.t, comparison.e_sim[:, j], label=f"joint {j + 1}")
            ax1.plot(comparison.t, comparison.e_pred[:, j], "--", color=line.get_color())
            ax2.plot(comparison.t, comparison.e_sim[:, j] - comparison.e_pred[:, j],
                     color=line.get_color())
        if comparison.run.first_saturation is not None:
            for ax_ in (ax1, ax2):
                ax_.axvline(comparison.run.first_saturation[0], color="r", lw=1.0)
        ax1.set(ylabel="error deviation [rad]",
                title=f"step: simulation (solid) vs linear prediction (dashed), "
                      f"start={comparison.start}")
        ax2.set(xlabel="t [s]", ylabel="simulation - prediction")
        ax1.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "prediction.png", dpi=110)
        plt.close(fig)
        written.append("prediction.png")
    return written


def _read_scenario(path: str | Path) -> dict[str, Any]:
    """The keys `analyze` reads from a scenario: [controller] kp, kv, mass_factor, type;
    [plant] mass_factor, fmu; [robot] model, urdf; [master] step. Missing keys keep the
    defaults. The loop's alpha is controller.mass_factor / plant.mass_factor: scaling every
    mass of plant and model alike leaves M_hat^-1 M and M^-1 g, so the loop, unchanged.
    Uses cosim.scenario (names of shipped scenarios work, the whole file is checked) when
    it is importable, else reads the TOML directly."""
    got: dict[str, Any] = {}
    try:
        from .scenario import load, robot_of
    except ImportError:  # pragma: no cover - analysis without the master
        load = None
    if load is not None:
        sc = load(path)
        ctrl, plant, master = sc["controller"], sc["plant"], sc["master"]
        got["robot"] = robot_of(sc)
        if plant["fmu"] != "default":
            fmu_file = Path(plant["fmu"])
            if not fmu_file.is_absolute() and sc.path is not None:
                fmu_file = sc.path.parent / fmu_file
            got["fmu"] = fmu_file
        elif sc["robot"]["model"] != "irb6620":
            got["fmu"] = None
        got["controller_type"] = ctrl["type"]
        got["kp"], got["kv"] = ctrl["kp"], ctrl["kv"]
        got["alpha"] = float(ctrl["mass_factor"]) / float(plant["mass_factor"])
        got["ts"] = master["step"]
        return got
    try:  # pragma: no cover - exercised only without cosim.scenario
        import tomllib as toml_reader
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        try:
            import tomli as toml_reader  # type: ignore[no-redef]
        except ModuleNotFoundError:
            raise ValueError("reading a scenario needs Python >= 3.11 (tomllib) or the "
                             "'tomli' package") from None
    p = Path(path)  # pragma: no cover
    if not p.is_file():
        raise ValueError(f"scenario file not found: {p}")
    try:
        doc = toml_reader.loads(p.read_text())
    except toml_reader.TOMLDecodeError as exc:
        raise ValueError(f"{p}: not valid TOML ({exc})") from None
    ctrl = doc.get("controller", {})
    for key, dst in (("kp", "kp"), ("kv", "kv"), ("type", "controller_type")):
        if key in ctrl:
            got[dst] = ctrl[key]
    got["alpha"] = float(ctrl.get("mass_factor", 1.0)) / float(
        doc.get("plant", {}).get("mass_factor", 1.0))
    if "step" in doc.get("master", {}):
        got["ts"] = doc["master"]["step"]
    return got


def _cli_vector(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of numbers: {text!r}") from None


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `analyze` command to a `soacosim` argparse subparsers object."""
    p = subparsers.add_parser(
        "analyze",
        help="linear analysis of the computed-torque loop (margins, alpha_max, poles)",
        description=(
            "Linearise the computed-torque loop of the IRB 6620 (or of a scenario's "
            "controller settings): per-joint poles, damping, natural frequency, gain and "
            "phase margins, bandwidth and alpha_max (the largest tolerable mass "
            "over-estimate of the controller's model) for the sampled loop; the MIMO "
            "closed loop's eigenvalues from the plant FMU's linearisation; a small step run "
            "beside its linear prediction. Writes DIR/analysis.json and PNG figures "
            "(root_locus, bode, step, prediction) and prints a table. Command-line values "
            "override the scenario's."),
    )
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario TOML file or shipped scenario name; read: [controller] "
                        "kp, kv, mass_factor, type; [plant] mass_factor (alpha = controller "
                        "/ plant mass factor), fmu; [robot] model, urdf; [master] step (the "
                        "sample time). Default: none (IRB 6620, kp=100, kv=20, Ts=1 ms, "
                        "delay 1, alpha=1)")
    p.add_argument("--kp", type=_cli_vector, default=None,
                   help="proportional gain K_p [1/s^2], one value or one per joint, "
                        "comma-separated (default 100)")
    p.add_argument("--kv", type=_cli_vector, default=None,
                   help="derivative gain K_v [1/s], one value or one per joint (default 20)")
    p.add_argument("--ts", type=float, default=None,
                   help="controller sample time [s], zero-order hold (default 0.001)")
    p.add_argument("--delay", type=int, default=None,
                   help="computational delay in samples, z^-delay (default 1)")
    p.add_argument("--alpha", type=float, default=None,
                   help="the controller model's mass factor: every mass and inertia times "
                        "alpha (default 1, the exact model)")
    p.add_argument("--q", type=_cli_vector, default=None,
                   help="operating point joint positions [rad], comma-separated "
                        "(default: a generic pose, at rest, holding gravity)")
    p.add_argument("--step", type=float, default=None,
                   help="reference step on every joint for the prediction run [rad] "
                        "(default 0.01; 0 skips the run)")
    p.add_argument("--duration", type=float, default=None,
                   help="length of the prediction run [s] (default 1.5)")
    p.add_argument("--fmu", default=None,
                   help="plant FMU (default: fmu.default_fmu(); the core if it is unavailable)")
    p.add_argument("--core", action="store_true",
                   help="use the core's dynamics instead of the FMU (no FMU needed)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory for analysis.json and the figures")
    p.set_defaults(func=run_cli)
    return p


def run_cli(args: argparse.Namespace) -> int:
    """The `analyze` handler: returns the exit status (1 if the loop is flagged unstable)."""
    settings: dict[str, Any] = dict(DEFAULTS)
    robot = Robot.irb6620()
    notes = []
    if args.scenario is not None:
        got = _read_scenario(args.scenario)
        robot = got.pop("robot", robot)
        kind = got.pop("controller_type", "ctc")
        if kind == "actc":
            notes.append("adaptive CTC: analysed as CTC with the initial (frozen) estimates")
        elif kind != "ctc":
            notes.append(f"controller type '{kind}' is not computed torque: this is the CTC "
                         "loop with the scenario's gains")
        settings.update(got)
    for key in ("kp", "kv", "ts", "delay", "alpha", "step", "duration"):
        value = getattr(args, key)
        if value is not None:
            settings[key] = value
    for key in ("kp", "kv"):
        v = settings[key]
        settings[key] = v[0] if isinstance(v, list) and len(v) == 1 else v
    if args.core:
        fmu_path = None
    elif args.fmu is not None or settings.get("fmu") is not None:
        fmu_path = Path(args.fmu if args.fmu is not None else settings["fmu"])
        if not fmu_path.is_file():
            raise ValueError(f"plant FMU not found: {fmu_path}")
    elif "fmu" in settings:
        fmu_path = None                 # a URDF robot without its own FMU
    else:
        fmu_path = default_fmu_path()
    res = analyze(robot, kp=settings["kp"], kv=settings["kv"], ts=float(settings["ts"]),
                  delay=int(settings["delay"]), alpha=float(settings["alpha"]), q=args.q,
                  fmu_path=fmu_path, step=float(settings["step"]),
                  duration=float(settings["duration"]), out_dir=args.out, notes=notes)
    print(format_table(res))
    unstable = any("UNSTABLE" in f for f in res["flags"])
    return 1 if unstable else 0


def format_table(res: dict[str, Any]) -> str:
    s = res["settings"]
    lines = [f"{res['robot']}: Ts={s['ts']} s, delay={s['delay']}, alpha={s['alpha']}, "
             f"plant linearisation: {res['plant_linearization']}",
             f"{'joint':>5} {'kp':>8} {'kv':>7} {'wn':>8} {'zeta':>6} {'GM':>8} {'PM deg':>7} "
             f"{'bw rad/s':>9} {'alpha_max':>9}"]

    def f(x: Any, fmt: str) -> str:
        return x if isinstance(x, str) else ("-" if x is None else format(x, fmt))

    for j in res["joints"]:
        sm = j["sampled"]
        wn, zt = sm["dominant_wn"], sm["dominant_zeta"]
        lines.append(f"{j['joint']:>5} {f(sm['kp'], '8.4g')} {f(sm['kv'], '7.4g')} "
                     f"{f(wn, '8.4g')} {f(zt, '6.3f')} {f(sm['gain_margin'], '8.4g')} "
                     f"{f(sm['phase_margin_deg'], '7.2f')} {f(sm['bandwidth'], '9.4g')} "
                     f"{f(j['alpha_max'], '9.4g')}")
    eig = res["mimo"]["eigenvalues"]
    lines.append("MIMO closed-loop eigenvalues: " + ", ".join(
        f"{re:.4g}{im:+.3g}j" if abs(im) > 1e-9 else f"{re:.4g}" for re, im in eig))
    if res["step"] is not None:
        st = res["step"]
        lines.append(f"step prediction ({st['start']} start): max deviation "
                     f"{100 * st['relative_deviation']:.3g} % of the peak "
                     f"{st['peak_error']:.4g} rad; saturated: {st['saturated']}")
    for flag in res["flags"]:
        lines.append(f"FLAG: {flag}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point (`python -m cosim.analysis analyze ...`) until cli.py wires it."""
    parser = argparse.ArgumentParser(prog="soacosim")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as exc:
        print(f"soacosim analyze: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
