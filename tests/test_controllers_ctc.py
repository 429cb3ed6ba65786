"""Computed-torque control with an exact model on the SOA dynamics (no FMU): the
tracking error must follow e'' + K_v e' + K_p e = 0 (eq. 4.14) from a perturbed start."""

from __future__ import annotations

import numpy as np

from controllers import InverseDynamicsInnerLoop, JointSines, PDOuterLoop
from plant.robot import Robot


def _ctc_rk4(robot, traj, outer, inner, q0, qd0, dt, steps):
    """RK4 on forward dynamics with the controller evaluated at every stage
    (a continuous-time controller)."""
    n = robot.dof
    x_in = {k: np.zeros(n) for k in ("q_d", "qd_d", "qdd_d", "q", "qd")}
    i_in = {k: np.zeros(n) for k in ("u", "q", "qd")}

    def f(t, q, qd):
        d = traj.outputs(t, {})
        for k in ("q_d", "qd_d", "qdd_d"):
            x_in[k][:] = d[k]
        x_in["q"][:], x_in["qd"][:] = q, qd
        i_in["u"][:] = outer.outputs(t, x_in)["u"]
        i_in["q"][:], i_in["qd"][:] = q, qd
        tau = inner.outputs(t, i_in)["tau"]
        return qd, robot.forward_dynamics(q, qd, tau)

    q, qd = q0.copy(), qd0.copy()
    E = np.empty((steps + 1, n))
    ts = dt * np.arange(steps + 1)
    for k in range(steps + 1):
        t = ts[k]
        E[k] = traj.evaluate(t)[0] - q
        if k == steps:
            break
        k1q, k1v = f(t, q, qd)
        k2q, k2v = f(t + dt / 2, q + dt / 2 * k1q, qd + dt / 2 * k1v)
        k3q, k3v = f(t + dt / 2, q + dt / 2 * k2q, qd + dt / 2 * k2v)
        k4q, k4v = f(t + dt, q + dt * k3q, qd + dt * k3v)
        q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return ts, E


def test_exact_model_error_follows_critically_damped_ode():
    robot = Robot.irb6620()
    traj = JointSines.irb6620_default()
    w = 10.0  # thesis gains: kp = 100, kv = 20 (eq. 4.21, zeta = 1)
    outer = PDOuterLoop.from_bandwidth(w, 1.0, robot.dof)
    inner = InverseDynamicsInnerLoop(robot)
    e0 = np.array([0.02, -0.015, 0.01, 0.03, -0.02, 0.025])
    ed0 = np.array([-0.05, 0.04, 0.1, -0.08, 0.06, 0.0])
    qd_0, qdd_0, _ = traj.evaluate(0.0)
    ts, E = _ctc_rk4(robot, traj, outer, inner, qd_0 - e0, qdd_0 - ed0, 1e-3, 1500)
    # closed form of e'' + 2 w e' + w^2 e = 0
    ref = (e0[None, :] + (ed0 + w * e0)[None, :] * ts[:, None]) * np.exp(-w * ts)[:, None]
    rel = np.max(np.abs(E - ref)) / np.max(np.abs(ref))
    assert rel <= 1e-6, rel
    # and the error really decayed (the test is not vacuous)
    assert np.max(np.abs(E[-1])) < 1e-4 * np.max(np.abs(e0))


def test_wrong_model_error_matches_linear_prediction():
    # docs/references.md §3: with the model scaled by alpha the error obeys
    # e'' + alpha Kv e' + alpha Kp e = (1 - alpha)(qdd_d + M^-1 C) -- checked at one instant
    robot = Robot.irb6620()
    alpha = 1.5
    outer = PDOuterLoop(100.0, 20.0, dof=6)
    inner = InverseDynamicsInnerLoop(robot.scaled(alpha))
    rng = np.random.default_rng(0)
    x = {k: rng.normal(scale=0.3, size=6) for k in ("q_d", "qd_d", "qdd_d", "q", "qd")}
    u = outer.outputs(0.0, x)["u"]
    tau = inner.outputs(0.0, {"u": u, "q": x["q"], "qd": x["qd"]})["tau"]
    qdd = robot.forward_dynamics(x["q"], x["qd"], tau)
    e, ed, edd = x["q_d"] - x["q"], x["qd_d"] - x["qd"], x["qdd_d"] - qdd
    minv_c = np.linalg.solve(robot.mass_matrix(x["q"]), robot.bias_forces(x["q"], x["qd"]))
    lhs = edd + alpha * 20 * ed + alpha * 100 * e
    np.testing.assert_allclose(lhs, (1 - alpha) * (x["qdd_d"] + minv_c), rtol=1e-8, atol=1e-8)
