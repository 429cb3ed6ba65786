"""Identities of rigid-body dynamics the SOA core must satisfy (no oracle library needed):
symmetry and definiteness of M, FD(ID) = id, tau = W m = Y pi, J qd = flange twist = d/dt
of the flange pose, power balance dE/dt = qd^T tau, and the model transformations."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from plant import Robot

_spec = importlib.util.spec_from_file_location(
    "plant_chains", Path(__file__).parent / "data" / "plant_chains.py"
)
chains = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(chains)

STATES = 30


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def with_friction(robot: Robot, seed: int) -> Robot:
    rng = np.random.default_rng(seed)
    n = robot.dof
    return robot._replace(viscous=rng.uniform(0.5, 5.0, n), coulomb=rng.uniform(0.5, 5.0, n),
                          armature=rng.uniform(0.1, 2.0, n))


ROBOTS = {
    "irb6620": Robot.irb6620(),
    "random7_prismatic": chains.random_chain(7, seed=70, prismatic=(2,), payload=True),
    "random12": chains.random_chain(12, seed=12),
}


def states(robot: Robot, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(STATES):
        yield chains.random_state(robot, rng)


@pytest.fixture(params=list(ROBOTS))
def robot(request) -> Robot:
    return ROBOTS[request.param]


def test_mass_matrix_spd_and_kinetic_energy(robot):
    for q, qd, _, _, _ in states(robot, 1):
        M = robot.mass_matrix(q)
        assert np.array_equal(M, M.T)
        assert np.linalg.eigvalsh(M)[0] > 0.0
        kinetic, _ = robot.energy(q, qd)
        assert rel(np.array(kinetic), np.array(0.5 * qd @ M @ qd)) < 1e-12


def test_forward_inverts_inverse(robot):
    for variant in (robot, with_friction(robot, 5)):
        for q, qd, qdd, _, f_tip in states(variant, 2):
            tau = variant.inverse_dynamics(q, qd, qdd)
            assert rel(variant.forward_dynamics(q, qd, tau), qdd) < 1e-9
            tau = variant.inverse_dynamics(q, qd, qdd, f_tip)
            assert rel(variant.forward_dynamics(q, qd, tau, f_tip), qdd) < 1e-9


def test_equation_of_motion_pieces(robot):
    """tau = M qdd + C(q, qd) + J^T f_tip, gravity = C(q, 0); friction and armature in."""
    for variant in (robot, with_friction(robot, 6)):
        for q, qd, qdd, _, f_tip in states(variant, 3):
            tau = variant.inverse_dynamics(q, qd, qdd, f_tip)
            rhs = (variant.mass_matrix(q) @ qdd + variant.bias_forces(q, qd)
                   + variant.jacobian(q).T @ f_tip)
            assert rel(tau, rhs) < 1e-12
            assert rel(variant.gravity_torques(q),
                       variant.inverse_dynamics(q, np.zeros_like(q), np.zeros_like(q))) < 1e-14


def test_friction_and_armature():
    robot = ROBOTS["random7_prismatic"]
    rough = with_friction(robot, 7)
    viscous, coulomb = rough.friction
    for q, qd, qdd, _, _ in states(robot, 4):
        assert rel(rough.mass_matrix(q), robot.mass_matrix(q) + np.diag(rough.armature)) < 1e-13
        extra = viscous * qd + coulomb * np.sign(qd) + rough.armature * qdd
        assert rel(rough.inverse_dynamics(q, qd, qdd), robot.inverse_dynamics(q, qd, qdd) + extra) \
            < 1e-12


def test_regressors(robot):
    m = robot.mass_parameters
    pi = robot.inertial_parameters
    for q, qd, qdd, _, _ in states(robot, 5):
        tau = robot.inverse_dynamics(q, qd, qdd)
        assert rel(robot.mass_regressor(q, qd, qdd) @ m, tau) < 1e-12
        assert rel(robot.regressor(q, qd, qdd) @ pi, tau) < 1e-12


def test_jacobian_twist_and_pose_derivative(robot):
    h = 1e-6
    for q, qd, _, _, _ in states(robot, 6):
        J = robot.jacobian(q)
        twist = robot.tip_twist(q, qd)
        assert rel(J @ qd, twist) < 1e-13
        Tp, Tm = robot.tip_pose(q + h * qd), robot.tip_pose(q - h * qd)
        R = robot.tip_pose(q)[:3, :3]
        v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ R.T  # dR/dt R^T = skew(omega)
        omega = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
        assert rel(np.concatenate([omega, v]), twist) < 1e-7
        assert np.max(np.abs(W + W.T)) < 1e-7 * np.max(np.abs(W))


def test_tip_positions_are_the_rows_tip_poses(robot):
    """tip_positions (one call for a whole log, metrics.flange_paths) gives the same bits
    as tip_pose per row, on 6, 7 and 12 joints; a bad row is named by row and joint."""
    Q = np.array([s[0] for s in states(robot, 8)])
    want = np.array([robot.tip_pose(q)[:3, 3] for q in Q])
    np.testing.assert_array_equal(robot.tip_positions(Q), want)
    np.testing.assert_array_equal(robot.tip_positions(Q[::-3].T.copy().T), want[::-3])
    assert robot.tip_positions(np.empty((0, robot.dof))).shape == (0, 3)
    with pytest.raises(ValueError, match=rf"shape \(m, {robot.dof}\), got \(3, {robot.dof + 1}\)"):
        robot.tip_positions(np.zeros((3, robot.dof + 1)))
    Q[4, robot.dof - 1] = np.inf
    with pytest.raises(ValueError, match=rf"q\[4, {robot.dof - 1}\] is not finite"):
        robot.tip_positions(Q)


def test_power_balance(robot):
    """dE/dt = qd^T tau without friction, along q(t) = q + t qd + t^2/2 qdd (armature in)."""
    variant = robot._replace(armature=np.linspace(0.2, 1.0, robot.dof))
    h = 1e-5
    def energy(t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> float:
        return sum(variant.energy(q + t * qd + 0.5 * t * t * qdd, qd + t * qdd))

    for q, qd, qdd, _, _ in states(variant, 7):
        dE = (energy(h, q, qd, qdd) - energy(-h, q, qd, qdd)) / (2 * h)
        power = qd @ variant.inverse_dynamics(q, qd, qdd)
        # Scale by sum |qd_i tau_i| (power can cancel); truncation error here is ~1e-9.
        assert abs(dE - power) <= 1e-7 * np.sum(np.abs(qd * variant.inverse_dynamics(q, qd, qdd)))


def test_potential_energy_gradient_is_gravity(robot):
    h = 1e-6
    for q, _, _, _, _ in states(robot, 8):
        zero = np.zeros(robot.dof)
        grad = np.array([(robot.energy(q + h * e, zero)[1] - robot.energy(q - h * e, zero)[1])
                         / (2 * h) for e in np.eye(robot.dof)])
        assert rel(grad, robot.gravity_torques(q)) < 1e-7


def test_payload_equals_merged_last_link():
    base = chains.random_chain(7, seed=71, prismatic=(4,))
    rng = np.random.default_rng(3)
    mass, com = 4.0, rng.uniform(-0.1, 0.1, 3)
    inertia = chains.random_inertia(rng, mass, 0.1)
    loaded = base.with_payload(mass, com, inertia)
    # By hand: the payload in the last body frame, merged by the parallel-axis theorem.
    R_t, p_t = base.tip_frame
    last = base.link(base.dof - 1)
    c_pay = p_t + R_t @ com
    I_pay = R_t @ inertia @ R_t.T
    m_tot = last["mass"] + mass
    c_tot = (last["mass"] * last["com"] + mass * c_pay) / m_tot

    def shift(m, d):
        return m * (d @ d * np.eye(3) - np.outer(d, d))

    I_tot = (last["inertia"] + shift(last["mass"], last["com"] - c_tot) + I_pay
             + shift(mass, c_pay - c_tot))
    masses = base.masses
    masses[-1] = m_tot
    coms = np.array([base.link(k)["com"] for k in range(base.dof)])
    coms[-1] = c_tot
    inertias = np.array([base.link(k)["inertia"] for k in range(base.dof)])
    inertias[-1] = I_tot
    merged = base._replace(mass=masses, com=coms, inertia=inertias)
    assert loaded.payload.mass == mass and base.payload.mass == 0.0  # original unchanged
    assert rel(loaded.inertial_parameters, merged.inertial_parameters) < 1e-13
    for q, qd, qdd, tau, f_tip in states(base, 9):
        assert rel(loaded.inverse_dynamics(q, qd, qdd, f_tip),
                   merged.inverse_dynamics(q, qd, qdd, f_tip)) < 1e-12
        assert rel(loaded.mass_matrix(q), merged.mass_matrix(q)) < 1e-12
        assert rel(loaded.forward_dynamics(q, qd, tau), merged.forward_dynamics(q, qd, tau)) < 1e-10
        assert rel(np.array(loaded.energy(q, qd)), np.array(merged.energy(q, qd))) < 1e-12
        W = loaded.mass_regressor(q, qd, qdd)
        assert W.shape == (base.dof, base.dof + 1)
        assert rel(W @ loaded.mass_parameters, merged.inverse_dynamics(q, qd, qdd)) < 1e-12


def test_scaled_scales_inertial_terms_exactly():
    robot = with_friction(ROBOTS["random7_prismatic"], 8)
    alpha = 1.7
    big = robot.scaled(alpha)
    viscous, coulomb = robot.friction
    arm = np.diag(robot.armature)
    for q, qd, _, _, _ in states(robot, 10):
        friction = viscous * qd + coulomb * np.sign(qd)
        assert rel(big.mass_matrix(q) - arm, alpha * (robot.mass_matrix(q) - arm)) < 1e-13
        assert rel(big.bias_forces(q, qd) - friction,
                   alpha * (robot.bias_forces(q, qd) - friction)) < 1e-13
        assert rel(big.gravity_torques(q), alpha * robot.gravity_torques(q)) < 1e-13
    assert np.array_equal(robot.scaled(1.0).inertial_parameters, robot.inertial_parameters)


def test_with_masses_matches_mass_regressor(robot):
    rng = np.random.default_rng(11)
    m_new = robot.masses * rng.uniform(0.5, 2.0, robot.dof)
    other = robot.with_masses(m_new)
    assert np.array_equal(other.masses, m_new)
    params = other.mass_parameters
    for q, qd, qdd, _, _ in states(robot, 11):
        W = robot.mass_regressor(q, qd, qdd)
        assert rel(other.mass_regressor(q, qd, qdd), W) < 1e-12  # W does not depend on m
        assert rel(W @ params, other.inverse_dynamics(q, qd, qdd)) < 1e-12


def test_immutability():
    robot = Robot.irb6620()
    before = robot.inertial_parameters.copy()
    robot.scaled(2.0)
    robot.with_masses(robot.masses * 3)
    robot.with_payload(10.0, (0, 0, 0.1), np.eye(3) * 0.1)
    assert np.array_equal(robot.inertial_parameters, before)
    assert robot.payload.mass == 0.0


def test_invariance_under_base_translation():
    """Moving the whole robot far from the base origin changes no joint-space quantity
    (gravity is uniform): guards the recursions that refer moments to the base origin."""
    robot = ROBOTS["random7_prismatic"]
    origin = np.array([robot.link(k)["origin"] for k in range(robot.dof)])
    origin[0] += (60.0, -35.0, 20.0)
    far = robot._replace(joint_origin=origin)
    for q, qd, qdd, tau, f_tip in states(robot, 12):
        M = robot.mass_matrix(q)
        assert rel(far.mass_matrix(q), M) < 1e-12
        assert rel(far.inverse_dynamics(q, qd, qdd, f_tip),
                   robot.inverse_dynamics(q, qd, qdd, f_tip)) < 1e-12
        assert rel(far.forward_dynamics(q, qd, tau), robot.forward_dynamics(q, qd, tau)) < 1e-10
        assert rel(far.regressor(q, qd, qdd) @ far.inertial_parameters,
                   robot.inverse_dynamics(q, qd, qdd)) < 1e-12
        assert rel(far.jacobian(q), robot.jacobian(q)) < 1e-12


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (0, 1e-9, 1),
                                  (1, -1e-12, 0), (0.3, -0.5, 0.8)])
@pytest.mark.parametrize("joint_type", ["revolute", "prismatic"])
@pytest.mark.parametrize("rotated", [False, True])
def test_joint_kinematics_against_rodrigues(axis, joint_type, rotated):
    """Two joints, so that both the base and an inboard body feed the joint frame; the
    flange pose against scipy's rotation-vector map (frame-aligned axes take a shortcut
    in the C++ kinematics, nearly aligned ones must not)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    R_j = np.tile(np.eye(3), (2, 1, 1))
    if rotated:
        R_j = Rotation.random(2, random_state=rng).as_matrix()
    p_j = rng.uniform(-0.5, 0.5, (2, 3))
    robot = Robot(name="two", link_names=["a", "b"], joint_names=["ja", "jb"],
                  joint_types=["revolute", joint_type], joint_origin=p_j, joint_rotation=R_j,
                  axis=[(0.2, 0.9, -0.3), axis], mass=[1.0, 1.0], com=np.zeros((2, 3)),
                  inertia=[np.eye(3) * 0.1] * 2, tip_origin=(0.1, 0.2, 0.3))
    u = [robot.link(k)["axis"] for k in range(2)]
    for q in rng.uniform(-2.0, 2.0, (10, 2)):
        R0 = R_j[0] @ Rotation.from_rotvec(u[0] * q[0]).as_matrix()
        O0 = p_j[0]
        if joint_type == "revolute":
            R1 = R0 @ R_j[1] @ Rotation.from_rotvec(u[1] * q[1]).as_matrix()
            O1 = O0 + R0 @ p_j[1]
        else:
            R1 = R0 @ R_j[1]
            O1 = O0 + R0 @ p_j[1] + R1 @ u[1] * q[1]
        T = robot.forward_kinematics(q)
        np.testing.assert_allclose(T[1, :3, :3], R1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(T[1, :3, 3], O1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(T[2, :3, 3], O1 + R1 @ [0.1, 0.2, 0.3], rtol=0, atol=1e-14)
