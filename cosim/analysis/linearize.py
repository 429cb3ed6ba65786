"""Operating points and the linearised plant (from the FMU and from the core).

Part of cosim.analysis (see its package docstring).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from plant.robot import Robot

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
    """The names of the plant's 2n states, q[1..n] then qd[1..n] (1-based, as the FMU)."""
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
            self._open = False
            close_fmu(self.fmu, self._dir)


def close_fmu(fmu: Any, unzip_dir: str) -> None:
    """Terminate and free an fmpy instance and delete its extracted files."""
    import shutil

    try:
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzip_dir, ignore_errors=True)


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
