"""The composite (least-squares) ACTC law and the sampled-update stability analysis, on
the SOA dynamics with an RK4 plant (no FMU); oracles: the plant's own masses, the
eigenvalues of the frozen loop simulated step by step, and CTC on the same wrong model."""

from __future__ import annotations

import numpy as np
import pytest
from test_controllers_adaptive import _run

from controllers import (
    AdaptiveCTC,
    InverseDynamicsInnerLoop,
    JointSines,
    PayloadAdaptiveCTC,
    PDOuterLoop,
    pseudo_inertia,
    sampled_gain_limit,
    sampled_update_radius,
)
from controllers.adaptive import lyapunov_P
from plant.robot import Robot

DT = 1e-3


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.irb6620()


@pytest.fixture(scope="module")
def traj() -> JointSines:
    return JointSines.irb6620_default()


@pytest.mark.parametrize("factor", [0.5, 2.0])
def test_composite_identifies_every_mass_whatever_the_model(robot, traj, factor):
    """The least-squares gain sets its own rate from the data: the same default setting
    recovers all six true masses from a model at x0.5 and at x2 within 3 s, and the
    settled error falls to what CTC reaches with the exact model."""
    model = robot.scaled(factor)
    m0 = model.masses
    actc = AdaptiveCTC(model, 100.0, 20.0, 0.0, 0.1 * m0, 10 * m0, adaptation="composite")
    rms = _run(robot, traj, actc, 3.0, "actc")
    np.testing.assert_allclose(actc.estimates / robot.masses, 1.0, atol=1e-3)
    exact = _run(robot, traj, (PDOuterLoop(100.0, 20.0, dof=6),
                               InverseDynamicsInnerLoop(robot)), 3.0, "ctc")
    wrong = _run(robot, traj, (PDOuterLoop(100.0, 20.0, dof=6),
                               InverseDynamicsInnerLoop(model)), 3.0, "ctc")
    assert rms < 1.1 * exact, (rms, exact)
    assert rms < wrong / 100.0, (rms, wrong)
    # the gain shrank from the prior (data outweigh it) and stays symmetric positive definite
    P = actc.gain
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
    assert np.linalg.eigvalsh(P)[0] > 0.0
    assert np.trace(P) < 1e-3 * np.trace(np.diag((1000.0 * m0) ** 2))


def test_composite_parameters_are_checked(robot):
    m0 = robot.masses
    with pytest.raises(ValueError, match="adaptation = 'rls'; allowed: gradient, composite"):
        AdaptiveCTC(robot, 100.0, 20.0, 0.0, 0.1 * m0, 10 * m0, adaptation="rls")
    with pytest.raises(ValueError, match="forgetting must be finite and >= 0"):
        AdaptiveCTC(robot, 100.0, 20.0, 0.0, 0.1 * m0, 10 * m0, adaptation="composite",
                    forgetting=-1.0)
    with pytest.raises(ValueError, match="gamma\\[0\\] = 0.0"):  # gradient needs Gamma > 0
        AdaptiveCTC(robot, 100.0, 20.0, 0.0, 0.1 * m0, 10 * m0)


def _simulated_radius(model, kp, kv, gamma, q, qd, qdd, steps=4000):
    """Growth rate of the frozen sampled loop by iterating it: e, e' and the estimate
    error advanced step by step as the master would (torque held, then one Euler step of
    eq. 5.19), independent of the transition matrix that sampled_update_radius builds."""
    n = model.dof
    W = model.mass_regressor(q, qd, qdd)
    G = np.linalg.solve(model.mass_matrix(q), W)
    P = lyapunov_P(kp, kv, dof=n)
    rng = np.random.default_rng(0)
    e, ed, mt = rng.normal(size=n), rng.normal(size=n), rng.normal(size=W.shape[1])
    log_growth = 0.0
    for _ in range(steps):
        acc = -kp * e - kv * ed + G @ mt
        b = P[n:, :n] @ e + P[n:, n:] @ ed
        e, ed, mt = e + DT * ed + 0.5 * DT**2 * acc, ed + DT * acc, mt - DT * gamma * (G.T @ b)
        size = np.sqrt(e @ e + ed @ ed + mt @ mt)
        log_growth += np.log(size)
        e, ed, mt = e / size, ed / size, mt / size
    return float(np.exp(log_growth / steps))


def test_sampled_update_radius_matches_the_iterated_loop(robot, traj):
    q, qd, qdd = traj.evaluate(3.0)
    shape = robot.masses ** 2
    c = sampled_gain_limit(robot, 100.0, 20.0, shape, [(q, qd, qdd)])
    for mult, unstable in ((0.5, False), (2.0, True)):
        rho = sampled_update_radius(robot, 100.0, 20.0, mult * c * shape, q, qd, qdd)
        assert (rho > 1.0) == unstable, (mult, rho)
        sim = _simulated_radius(robot, 100.0, 20.0, mult * c * shape, q, qd, qdd)
        assert sim == pytest.approx(rho, rel=2e-3), (mult, sim, rho)


def test_payload_adaptive_identifies_an_offset_payload(robot, traj):
    """150 kg at CoM (0.1, 0, 0.2) m in flange axes, a 0.1 m sphere: the estimate from a
    model without payload reaches the plant's payload (the oracle: Robot.with_payload),
    and the pseudo-inertia stays positive definite at every step (checked by the block
    and here on the final estimate)."""
    inertia = np.diag([0.6, 0.6, 0.6])
    plant = robot.with_payload(150.0, com=(0.1, 0.0, 0.2), inertia=inertia)
    blk = PayloadAdaptiveCTC(robot, 100.0, 20.0)
    rms = _run(plant, traj, blk, 3.0, "actc")
    mass, com, inertia_hat = blk.payload()
    assert mass == pytest.approx(150.0, rel=1e-3)
    np.testing.assert_allclose(com, [0.1, 0.0, 0.2], atol=1e-3)
    np.testing.assert_allclose(inertia_hat, inertia, atol=0.1)
    assert blk.consistent_steps == 3000
    assert np.linalg.eigvalsh(pseudo_inertia(blk.estimates))[0] > 0.0
    ctc = _run(plant, traj, (PDOuterLoop(100.0, 20.0, dof=6), InverseDynamicsInnerLoop(robot)),
               3.0, "ctc")
    assert rms < ctc / 10.0, (rms, ctc)


def test_pseudo_inertia_is_consistency():
    """J > 0 for real bodies (every IRB 6620 link), not for a body breaking the triangle
    inequality (Ixx > Iyy + Izz about the CoM) though its inertia is positive definite."""
    robot = Robot.irb6620()
    pi = robot.inertial_parameters.reshape(6, 10)
    for p in pi:
        assert np.linalg.eigvalsh(pseudo_inertia(p))[0] > 0.0
    bad = np.array([1.0, 0, 0, 0, 3.0, 0, 0, 1.0, 0, 1.0])  # Ixx = 3 > Iyy + Izz = 2
    assert np.all(np.linalg.eigvalsh(bad[4:].take([0, 1, 2, 1, 3, 4, 2, 4, 5]).reshape(3, 3))
                  > 0)
    assert np.linalg.eigvalsh(pseudo_inertia(bad))[0] < 0.0
