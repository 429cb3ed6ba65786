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
    PDOuterLoop,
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
