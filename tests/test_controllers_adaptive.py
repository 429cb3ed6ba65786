"""Adaptive computed-torque (thesis chapter 5) and Slotine-Li on the IRB 6620 SOA
dynamics (no FMU): Lyapunov P against eq. 5.29, the Slotine-Li regressor against
Christoffel symbols from finite differences of M(q), and closed-loop runs at 1 kHz with
the controller's masses x1.5 compared with CTC on the same wrong model."""

from __future__ import annotations

import numpy as np
import pytest
from rk4 import rk4_step

from controllers import (
    THESIS_GAMMA,
    AdaptiveCTC,
    InverseDynamicsInnerLoop,
    JointSines,
    PDOuterLoop,
    SlotineLi,
    lyapunov_P,
    slotine_li_regressor,
)
from plant.robot import Robot

DT = 1e-3


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.irb6620()


@pytest.fixture(scope="module")
def traj() -> JointSines:
    return JointSines.irb6620_default()


def test_lyapunov_P_matches_closed_form_5_29():
    kp, kv, n = 100.0, 20.0, 6
    P = lyapunov_P(kp, kv, dof=n)
    eye = np.eye(n)
    closed = 0.25 * np.block([[(2 * kp + kv) * eye, eye], [eye, 2 * eye]])
    np.testing.assert_allclose(P, closed, rtol=1e-12, atol=1e-12)
    # and it solves A^T P + P A = -Q with eq. 5.33's Q, k_v - 1/2 (typo corrected)
    A = np.block([[0 * eye, eye], [-kp * eye, -kv * eye]])
    Q = np.diag(np.r_[np.full(n, kp / 2), np.full(n, kv - 0.5)])
    np.testing.assert_allclose(A.T @ P + P @ A, -Q, atol=1e-10)
    m = Robot.irb6620().masses
    b = AdaptiveCTC(Robot.irb6620(), kp, kv, THESIS_GAMMA, 0.1 * m, 3 * m)
    np.testing.assert_allclose(b.P, closed, rtol=1e-12, atol=1e-12)


def _christoffel_C(robot, q, qd, h=1e-6):
    """C(q, qd) with C_kj = sum_i c_ijk qd_i, c_ijk = 1/2 (dM_kj/dq_i + dM_ki/dq_j -
    dM_ij/dq_k), from central differences of the mass matrix."""
    n = robot.dof
    dM = np.empty((n, n, n))  # dM[i] = dM/dq_i
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        dM[i] = (robot.mass_matrix(q + e) - robot.mass_matrix(q - e)) / (2 * h)
    C = np.zeros((n, n))
    for k in range(n):
        for j in range(n):
            C[k, j] = sum(0.5 * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i]
                          for i in range(n))
    return C, np.einsum("ijk,i->jk", dM, qd)


def test_slotine_li_regressor_is_christoffel_factorisation(robot):
    rng = np.random.default_rng(8)
    m = robot.masses
    for _ in range(3):
        q, qd, qdr, qddr = (rng.uniform(-1, 1, 6) for _ in range(4))
        C, Mdot = _christoffel_C(robot, q, qd)
        Y = slotine_li_regressor(robot, q, qd, qdr, qddr)
        ref = robot.mass_matrix(q) @ qddr + C @ qdr + robot.gravity_torques(q)
        np.testing.assert_allclose(Y @ m, ref, rtol=1e-6, atol=1e-5 * np.abs(ref).max())
        # the property the Slotine-Li proof needs: M_dot - 2 C skew-symmetric
        S = Mdot - 2 * C
        assert np.max(np.abs(S + S.T)) < 1e-5 * np.max(np.abs(S))
    # the block builds the same Y in place
    sl = SlotineLi(robot, 10.0, 100.0, 1.0, 0.1 * m, 3 * m)
    x = {k: rng.uniform(-1, 1, 6) for k in ("q_d", "qd_d", "qdd_d", "q", "qd")}
    sl._regress(x)
    np.testing.assert_allclose(sl.s, (x["qd"] - x["qd_d"]) + 10 * (x["q"] - x["q_d"]),
                               rtol=1e-12, atol=1e-12)
    qt, qtd = x["q"] - x["q_d"], x["qd"] - x["qd_d"]
    Yref = slotine_li_regressor(robot, x["q"], x["qd"], x["qd_d"] - 10 * qt,
                                x["qdd_d"] - 10 * qtd)
    np.testing.assert_allclose(sl._W, Yref, rtol=1e-12, atol=1e-9)


def _run(plant, traj, ctrl, T, kind):
    """1 kHz discrete controller, torque held over the step, plant by RK4 on the SOA
    forward dynamics; starts on the trajectory (docs/references.md §3). The adaptive blocks get the
    plant's acceleration for the torque they just applied."""
    n = plant.dof
    steps = int(round(T / DT))
    q, qd, _ = traj.evaluate(0.0)
    x = {k: np.zeros(n) for k in ("q_d", "qd_d", "qdd_d", "q", "qd", "qdd")}
    ctc_in = {"u": None, "q": x["q"], "qd": x["qd"]}
    err = np.empty((steps, n))
    for k in range(steps):
        t = k * DT
        d = traj.outputs(t, {})
        for key in ("q_d", "qd_d", "qdd_d"):
            x[key][:] = d[key]
        x["q"][:], x["qd"][:] = q, qd
        err[k] = d["q_d"] - q
        if kind == "ctc":
            ctc_in["u"] = ctrl[0].outputs(t, x)["u"]
            tau = ctrl[1].outputs(t, ctc_in)["tau"].copy()
        else:
            tau = ctrl.outputs(t, x)["tau"].copy()
        a1 = plant.forward_dynamics(q, qd, tau)
        if kind != "ctc":
            x["qdd"][:] = a1
            ctrl.update(t, x)
        q, qd = rk4_step(plant, q, qd, tau, DT, a1)
    return float(np.sqrt(np.mean(err[steps // 2:] ** 2)))


def _mass_matrix_error(plant, traj, masses):
    """Mean Frobenius error of M(q) with the estimated masses along the trajectory:
    an oracle built from Robot.with_masses, independent of the block."""
    est = plant.with_masses(masses)
    Q = traj.sample(np.linspace(0.0, 10.0, 41))[0]
    return float(np.mean([np.linalg.norm(est.mass_matrix(q) - plant.mass_matrix(q)) for q in Q]))


@pytest.fixture(scope="module")
def ctc_rms(robot, traj):
    model = robot.scaled(1.5)
    return _run(robot, traj, (PDOuterLoop(100.0, 20.0, dof=6), InverseDynamicsInnerLoop(model)),
                10.0, "ctc")


@pytest.mark.parametrize("gain", ["thesis", "scaled"])
def test_actc_beats_ctc_with_masses_x1_5(robot, traj, ctc_rms, gain):
    model = robot.scaled(1.5)
    m0, m = model.masses, robot.masses
    gamma = THESIS_GAMMA if gain == "thesis" else AdaptiveCTC.gamma_scaled(m0, 5.0)
    actc = AdaptiveCTC(model, 100.0, 20.0, gamma, 0.1 * m0, 3.0 * m0)
    rms = _run(robot, traj, actc, 10.0, "actc")
    est = actc.estimates
    assert rms < ctc_rms, (rms, ctc_rms)
    # estimates move toward the true masses: total mass error and the inertia error
    # along the path both shrink (thesis gain: modestly, heavy links barely move;
    # docs/references.md §3)
    assert np.abs(est - m).sum() < np.abs(m0 - m).sum()
    e0, e1 = _mass_matrix_error(robot, traj, m0), _mass_matrix_error(robot, traj, est)
    if gain == "thesis":
        assert e1 < 0.95 * e0, (e0, e1)
    else:
        assert rms < 0.3 * ctc_rms, (rms, ctc_rms)
        assert e1 < 0.25 * e0, (e0, e1)
    np.testing.assert_array_equal(actc.outputs(10.0, {k: np.zeros(6) for k in (
        "q_d", "qd_d", "qdd_d", "q", "qd", "qdd")})["m_hat"], est)
    actc.reset(0.0)
    np.testing.assert_array_equal(actc.estimates, m0)


def test_slotine_li_tracks_and_estimates_converge(robot, traj, ctc_rms):
    model = robot.scaled(1.5)
    m0 = model.masses
    K_D = 10.0 * np.diag(model.mass_matrix(traj.evaluate(0.0)[0]))  # ~ CTC bandwidth 10 rad/s
    sl = SlotineLi(model, 10.0, K_D, AdaptiveCTC.gamma_scaled(m0, 0.5), 0.1 * m0, 3.0 * m0)
    rms = _run(robot, traj, sl, 20.0, "sl")
    assert rms < 0.1 * ctc_rms, (rms, ctc_rms)
    e0, e1 = _mass_matrix_error(robot, traj, m0), _mass_matrix_error(robot, traj, sl.estimates)
    assert e1 < 0.05 * e0, (e0, e1)


def test_actc_adapts_payload(robot, traj):
    plant = robot.with_payload(100.0, com=(0.1, 0.0, 0.0), inertia=np.diag([1.0, 1.0, 1.0]))
    model = robot.with_payload(50.0, com=(0.1, 0.0, 0.0), inertia=np.diag([0.5, 0.5, 0.5]))
    m0 = model.mass_parameters
    actc = AdaptiveCTC(model, 100.0, 20.0, AdaptiveCTC.gamma_scaled(m0, 5.0), 0.1 * m0, 3 * m0,
                       adapt_payload=True)
    assert actc.output_ports[1].width == 7
    _run(plant, traj, actc, 6.0, "actc")
    assert abs(actc.estimates[6] - 100.0) < 0.5 * abs(m0[6] - 100.0), actc.estimates
    # without payload adaptation the payload stays at the model's value
    fixed = AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.1 * m0[:6], 3 * m0[:6])
    assert fixed.output_ports[1].width == 6


def test_projection_keeps_bounds_and_sigma_leaks(robot):
    model = robot.scaled(1.5)
    m0 = model.masses
    rng = np.random.default_rng(1)
    x = {k: rng.uniform(-1, 1, 6) for k in ("q_d", "qd_d", "qdd_d", "q", "qd", "qdd")}
    x["q_d"] = x["q"] + 0.5  # a large error drives the estimates hard
    a = AdaptiveCTC(model, 100.0, 20.0, 1e9, 0.5 * m0, 2.0 * m0)
    for k in range(50):
        a.outputs(k * DT, x)
        a.update(k * DT, x)
    est = a.estimates
    assert np.all(est >= 0.5 * m0 - 1e-12) and np.all(est <= 2.0 * m0 + 1e-12)
    assert np.any(np.isclose(est, 0.5 * m0)) or np.any(np.isclose(est, 2.0 * m0))
    # sigma-modification alone (zero tracking error) pulls the estimates back to the model
    # (the numpy reference: its estimates can be set directly)
    s = AdaptiveCTC(model, 100.0, 20.0, 1.0, 0.1 * m0, 3 * m0, sigma=100.0, native=False)
    s._theta[:] = 2.0 * m0
    z = {k: np.zeros(6) for k in x}
    z["q"][:] = z["q_d"][:] = [0.1, 0.4, -0.2, 0.3, 0.8, -0.1]
    s.update(0.0, z)
    np.testing.assert_allclose(s.estimates, 2.0 * m0 - DT * 100.0 * m0, rtol=1e-12)
