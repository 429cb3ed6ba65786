"""Plant linearisation from the FMU's directional derivatives against central differences
of the core, the analytic gravity Jacobian, and the MIMO computed-torque closed loop."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import fmu
from cosim import analysis as an
from plant import Robot

_spec = importlib.util.spec_from_file_location(
    "plant_chains", Path(__file__).parent / "data" / "plant_chains.py")
chains = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(chains)

KP, KV = 100.0, 20.0


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def irb() -> Robot:
    return Robot.irb6620()


@pytest.fixture(scope="module")
def irb_fmu() -> Path:
    return fmu.default_fmu()


def central_jacobian(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.array(cols).T


OPS = {
    "rest": dict(q=None, qd=None, tau=None),
    "moving": dict(q=[0.1, 0.2, -0.5, 0.3, -0.4, 0.7], qd=[0.2, -0.3, 0.1, 0.5, -0.2, 0.4],
                   tau=[10.0, -2000.0, -500.0, 5.0, 3.0, 1.0]),
}


@pytest.mark.parametrize("which", sorted(OPS))
def test_fmu_linearisation_equals_core_central_differences(irb, irb_fmu, which) -> None:
    op = an.operating_point(irb, **OPS[which])
    P = an.linearize_fmu(irb_fmu, op, robot=irb)
    C = an.linearize_core(irb, op)
    assert rel(P.A, C.A) <= 1e-6
    assert rel(P.B, C.B) <= 1e-6
    # B is M^-1 in the acceleration rows: an independent check against the mass matrix
    np.testing.assert_allclose(P.B[6:] @ irb.mass_matrix(op.q), np.eye(6), atol=1e-9)
    assert P.state_labels == [f"q[{k}]" for k in range(1, 7)] + [f"qd[{k}]" for k in range(1, 7)]
    assert P.input_labels == [f"tau[{k}]" for k in range(1, 7)]
    assert P.output_labels == P.state_labels


def test_fmu_linearisation_of_a_prismatic_chain(tmp_path) -> None:
    robot = chains.random_chain(7, seed=7, prismatic=(3,))
    path = fmu.build(robot, tmp_path / "r7.fmu")
    rng = np.random.default_rng(3)
    q, qd, _, tau, _ = chains.random_state(robot, rng)
    op = an.operating_point(robot, q, 0.5 * qd / np.max(np.abs(qd)), tau)
    P = an.linearize_fmu(path, op, robot=robot)
    C = an.linearize_core(robot, op)
    assert rel(P.A, C.A) <= 1e-6 and rel(P.B, C.B) <= 1e-6


def test_fmu_of_another_robot_is_an_error(irb, irb_fmu) -> None:
    heavy = irb.scaled(2.0)
    with pytest.raises(ValueError, match="another robot"):
        an.linearize_fmu(irb_fmu, an.operating_point(heavy), robot=heavy)


@pytest.mark.parametrize("robot_name", ["irb", "prismatic", "payload"])
def test_gravity_jacobian_against_central_differences(irb, robot_name) -> None:
    robot = {"irb": irb, "prismatic": chains.random_chain(7, seed=7, prismatic=(3,)),
             "payload": chains.random_chain(5, seed=5, prismatic=(1,), payload=True)}[
        robot_name]
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = chains.random_state(robot, rng)[0]
        G = an.gravity_jacobian(robot, q)
        G_fd = central_jacobian(robot.gravity_torques, q)
        assert rel(G, G_fd) <= 1e-7
        np.testing.assert_allclose(G, G.T, atol=1e-9 * np.max(np.abs(G)))  # a Hessian


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(q=[0, 0, 2.0, 0, 0, 0]), r"q\[3\].*outside the joint range"),
        (dict(q=[0, -2.0, 0, 0, 0, 0]), r"q\[2\].*outside the joint range"),
        (dict(q=[0, math.nan, 0, 0, 0, 0]), r"q\[2\] is not finite"),
        (dict(qd=[0, 0, 0, math.inf, 0, 0]), r"qd\[4\] is not finite"),
        (dict(tau=[0, 0, 0, 0, math.nan, 0]), r"tau\[5\] is not finite"),
        (dict(q=[0, 0, 0]), "6 entries"),
    ],
)
def test_bad_operating_points_raise(irb, kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        an.operating_point(irb, **kwargs)


@pytest.mark.parametrize("q", [None, [0.4, -0.2, 0.6, -0.8, 1.1, 0.3]])
def test_exact_model_mimo_eigenvalues_are_minus_ten_double(irb, irb_fmu, q) -> None:
    op = an.operating_point(irb, q)
    P = an.linearize_fmu(irb_fmu, op, robot=irb)
    loop = an.mimo_closed_loop(P, irb, op, KP, KV)
    assert loop.law.method == "analytic"
    # eq. 4.15: the closed loop is exactly [[0, I], [-Kp, -Kv]] ...
    expect = np.block([[np.zeros((6, 6)), np.eye(6)], [-KP * np.eye(6), -KV * np.eye(6)]])
    assert np.max(np.abs(loop.system.A - expect)) <= 1e-9 * KP
    # ... its characteristic polynomial is (s^2 + Kv s + Kp)^6 (eq. 4.19) ...
    target = np.poly(np.full(12, -10.0))
    assert np.max(np.abs(loop.characteristic_polynomial() / target - 1.0)) <= 1e-6
    # ... and every eigenvalue is -10 to 1e-6 relative: each is a defective double root, so
    # an entry error e splits it by ~sqrt(e); exact derivatives keep e at roundoff level
    assert np.max(np.abs(loop.eigenvalues + 10.0)) <= 1e-6 * 10.0
    assert loop.stable


def test_central_difference_plant_splits_the_double_root(irb) -> None:
    # why the exact derivatives matter: the same test with the finite-difference plant fails
    op = an.operating_point(irb)
    loop = an.mimo_closed_loop(an.linearize_core(irb, op), irb, op, KP, KV)
    assert np.max(np.abs(loop.eigenvalues + 10.0)) > 1e-5


def test_non_defective_gains_give_the_exact_roots(irb, irb_fmu) -> None:
    op = an.operating_point(irb)
    loop = an.mimo_closed_loop(an.linearize_fmu(irb_fmu, op, robot=irb), irb, op, 100.0, 25.0)
    eig = np.sort(loop.eigenvalues.real)
    np.testing.assert_allclose(eig, np.repeat([-20.0, -5.0], 6), rtol=1e-9)
    assert np.max(np.abs(loop.eigenvalues.imag)) <= 1e-9


@pytest.mark.parametrize("alpha", [0.5, 1.5])
def test_mismatched_mimo_loop_against_the_nonlinear_closed_loop(irb, irb_fmu, alpha) -> None:
    """Oracle: central differences of the whole nonlinear closed loop
    x' = [qd; FD(q, qd, tau_law(q, qd))] through the core, about the point where the
    mismatched controller holds the robot at rest."""
    model = irb.scaled(alpha)
    q0 = an.default_pose(irb)
    q_d = an.holding_reference(irb, model, q0, KP)
    op = an.operating_point(irb, q0)        # at rest; tau = g(q0), which the law produces
    np.testing.assert_allclose(an.ctc_law(model, q0, np.zeros(6), q_d, np.zeros(6),
                                          np.zeros(6), np.full(6, KP), np.full(6, KV)),
                               op.tau, rtol=1e-9, atol=1e-9)
    loop = an.mimo_closed_loop(an.linearize_fmu(irb_fmu, op, robot=irb), model, op, KP, KV,
                               q_d=q_d)
    kp, kv, z = np.full(6, KP), np.full(6, KV), np.zeros(6)

    def field(x: np.ndarray) -> np.ndarray:
        tau = an.ctc_law(model, x[:6], x[6:], q_d, z, z, kp, kv)
        return np.concatenate([x[6:], irb.forward_dynamics(x[:6], x[6:], tau)])

    A_fd = central_jacobian(field, op.x, 1e-5)
    assert rel(loop.system.A, A_fd) <= 1e-6
    eig_fd = np.linalg.eigvals(A_fd)
    cost = np.abs(loop.eigenvalues[:, None] - eig_fd[None, :])
    rows, cols = linear_sum_assignment(cost)         # pair each eigenvalue with its nearest
    assert np.max(cost[rows, cols]) <= 1e-5 * np.max(np.abs(eig_fd))
    assert loop.stable
    # the mass factor changes the decoupled poles from -10: alpha Kp, alpha Kv and the
    # mismatch's gravity stiffness (1 - alpha) M^-1 dg/dq couple the joints
    assert np.max(np.abs(loop.eigenvalues + 10.0)) > 1.0


def test_negative_gains_give_an_unstable_mimo_loop(irb, irb_fmu) -> None:
    op = an.operating_point(irb)
    loop = an.mimo_closed_loop(an.linearize_fmu(irb_fmu, op, robot=irb), irb, op, -KP, KV)
    assert not loop.stable
    assert np.max(loop.eigenvalues.real) > 0.0


def test_sampled_mimo_loop_matches_the_joint_loop(irb, irb_fmu) -> None:
    op = an.operating_point(irb)
    P = an.linearize_fmu(irb_fmu, op, robot=irb)
    joint = an.joint_loop(KP, KV, ts=1e-3, delay=1).poles
    expect = np.repeat(joint, 6)

    def distance(z: np.ndarray) -> float:
        cost = np.abs(z[:, None] - expect[None, :])
        rows, cols = linear_sum_assignment(cost)
        return float(np.max(cost[rows, cols]))

    # without gravity (plant: double integrators through M^-1; law: M (Kp e + Kv e')) the
    # MIMO construction must reproduce the scalar sampled loop exactly
    M = irb.mass_matrix(op.q)
    bare = an._plant_ss(np.block([[np.zeros((6, 6)), np.eye(6)], [np.zeros((6, 12))]]),
                        P.B, "bare")
    bare_law = an.LawLinearization(op.tau, np.hstack([-KP * M, -KV * M]),
                                   np.zeros((6, 18)), "test")
    for delay in (0, 1, 2):
        z = an.sampled_mimo_eigenvalues(bare, bare_law, 1e-3, delay)
        expect = np.repeat(an.joint_loop(KP, KV, ts=1e-3, delay=delay).poles, 6)
        assert distance(z) <= 1e-6
    # with the exact model, the gravity stiffness acts within each hold interval before the
    # law compensates it at the next sample: the poles move, but only slightly
    expect = np.repeat(joint, 6)
    law = an.linearize_law(irb, op.q, op.qd, op.q, KP, KV)
    assert distance(an.sampled_mimo_eigenvalues(P, law, 1e-3, 1)) <= 1e-3
    # the 40 Hz loop with a 2x mass over-estimate is beyond alpha_max = 1.84: unstable
    kp, kv = (2 * np.pi * 40) ** 2, 4 * np.pi * 40
    law = an.linearize_law(irb.scaled(2.0), op.q, op.qd, op.q, kp, kv)
    assert np.max(np.abs(an.sampled_mimo_eigenvalues(P, law, 1e-3, 1))) > 1.0
    law = an.linearize_law(irb.scaled(1.7), op.q, op.qd, op.q, kp, kv)
    assert np.max(np.abs(an.sampled_mimo_eigenvalues(P, law, 1e-3, 1))) < 1.0


def test_inconsistent_linearisation_point_is_an_error(irb, irb_fmu) -> None:
    # a mismatched law on the reference q_d = q0 gives alpha g(q0), not the g(q0) at which
    # the plant was linearised
    op = an.operating_point(irb)
    P = an.linearize_fmu(irb_fmu, op, robot=irb)
    with pytest.raises(ValueError, match="holding_reference"):
        an.mimo_closed_loop(P, irb.scaled(1.5), op, KP, KV)
