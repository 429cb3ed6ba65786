"""A fixed-step CTC loop over the FMU or the core, and the exact linear prediction of a small step.

Part of cosim.analysis (see its package docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant.robot import Robot

from .linearize import (
    OperatingPoint,
    _gain,
    _vector,
    close_fmu,
    linearize_core,
    linearize_fmu,
    operating_point,
)
from .mimo import _affine_zoh, linearize_law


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
            self._open = False
            close_fmu(self.fmu, self._dir)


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

    from ..core.diagram import Diagram
    from ..core.fmu_block import FMUBlock
    from ..core.master import simulate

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
    q0 = operating_point(true_robot, q0).q
    r0, ref = _step_references(true_robot, model, q0, kp_v, step, start)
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
    X, Xc = _linear_step_response(plant, true_robot, model, q0, ref, kp_v, kv_v, ts, delay,
                                  tau_hold, steps)
    e0 = r0 - q0                            # error before the step (0 for 'hold')
    e_sim = (ref - run.q) - e0
    e_pred = (ref - (q0 + X[:, :n])) - e0
    e_cont = (ref - (q0 + Xc[:, :n])) - e0
    e_joint = None
    if alpha is not None:
        e_joint = _joint_ode_errors(true_robot, q0, tau_hold, kp_v, kv_v, alpha, start,
                                    ref - r0, ts, steps)
    return _compared(start, alpha, run, e_sim, e_pred, e_cont, e_joint, ts)


def _step_references(true_robot: Robot, model: Robot, q0: np.ndarray, kp_v: np.ndarray,
                     step: Any, start: str) -> tuple[np.ndarray, np.ndarray]:
    """(the reference before the step, the stepped one) for step_prediction's `start`; the
    stepped one checked against the joint ranges."""
    n = model.dof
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
    return r0, ref


def _linear_step_response(plant: Robot | str | Path, true_robot: Robot, model: Robot,
                          q0: np.ndarray, ref: np.ndarray, kp_v: np.ndarray,
                          kv_v: np.ndarray, ts: float, delay: int, tau_hold: np.ndarray,
                          steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The state deviations (steps + 1, 2n) from (q0, at rest) predicted by the closed loop
    linearised once about q0 and the stepped reference: the sampled loop (ZOH plant, static
    law, the simulation's delay line) and the same linearisation closed in continuous time."""
    n = model.dof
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
    return X, Xc


def _joint_ode_errors(true_robot: Robot, q0: np.ndarray, tau_hold: np.ndarray,
                      kp_v: np.ndarray, kv_v: np.ndarray, alpha: float, start: str,
                      step: np.ndarray, ts: float, steps: int) -> np.ndarray:
    """The textbook per-joint prediction, eq. 4.14 with alpha:
    e'' + alpha kv e' + alpha kp e = (1 - alpha) M^-1 g (constant), from e = step at rest."""
    n = kp_v.size
    e_joint = np.zeros((steps + 1, n))
    if start == "hold":
        d = (1.0 - alpha) * np.linalg.solve(true_robot.mass_matrix(q0), tau_hold)
    else:
        d = np.zeros(n)
    for j in range(n):
        Aj = np.array([[0.0, 1.0], [-alpha * kp_v[j], -alpha * kv_v[j]]])
        Pj, _, cj = _affine_zoh(Aj, np.zeros((2, 1)), np.array([0.0, d[j]]), ts)
        z = np.array([step[j], 0.0])
        for k in range(steps + 1):
            e_joint[k, j] = z[0]
            z = Pj @ z + cj
    return e_joint


def _compared(start: str, alpha: float | None, run: CtcRun, e_sim: np.ndarray,
              e_pred: np.ndarray, e_cont: np.ndarray, e_joint: np.ndarray | None,
              ts: float) -> StepComparison:
    """The comparison over the span before the first saturation (where the linear
    prediction stops holding), flagged when there is one."""
    steps = run.t.size - 1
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
