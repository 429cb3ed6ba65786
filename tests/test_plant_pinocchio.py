"""The SOA core against Pinocchio, an independent rigid-body library, on the same models.

Each model goes through its own Robot.to_urdf and pin.buildModelFromUrdf, so the URDF
writer is tested too. Over 100 random states per model: tau (rnea), M (crba), C
(nonLinearEffects), qdd (aba), the flange Jacobian and pose, the tip wrench in tau and
qdd, and the full regressor, each to 1e-9 relative (infinity norms).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pinocchio as pin  # the oracle: in the [test] extra, so a missing one fails
import pytest

_spec = importlib.util.spec_from_file_location(
    "plant_chains", Path(__file__).parent / "data" / "plant_chains.py"
)
chains = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(chains)

STATES = 100
TOL = 1e-9
# Pinocchio's dynamic parameters per body: m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz; ours put
# Ixz before Iyy. PIN_ORDER[i] is the pin index of our parameter i.
PIN_ORDER = [0, 1, 2, 3, 4, 5, 7, 6, 8, 9]


def assert_rel(ours: np.ndarray, ref: np.ndarray, what: str) -> None:
    err = np.max(np.abs(ours - ref))
    scale = np.max(np.abs(ref))
    assert err <= TOL * scale, f"{what}: max |ours - pin| = {err:.3e}, |pin| = {scale:.3e}"


class Peer:
    """A Pinocchio model and data built from the robot's own URDF."""

    def __init__(self, robot, urdf: Path) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf))
        # URDF carries no gravity; pin's default must be replaced by the robot's.
        self.model.gravity = pin.Motion(np.asarray(robot.gravity, float), np.zeros(3))
        assert np.array_equal(self.model.gravity.linear, robot.gravity)
        assert np.array_equal(self.model.gravity.angular, np.zeros(3))
        assert self.model.nq == self.model.nv == robot.dof
        self.data = self.model.createData()
        self.flange = self.model.getFrameId("flange")
        self.last = self.model.frames[self.flange].parentJoint
        assert self.last == robot.dof

    def fext(self, q: np.ndarray, f_tip: np.ndarray) -> list:
        """Our f_tip (the wrench the flange exerts on the environment, [torque about the
        flange origin; force], world axes) as pin's fext: the force the environment applies
        ON the last joint's body, in that joint's local frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        p_tip = self.data.oMf[self.flange].translation
        force = -f_tip[3:]
        moment_world_origin = -f_tip[:3] + np.cross(p_tip, force)
        f_world = pin.Force(force, moment_world_origin)
        fext = [pin.Force.Zero() for _ in range(self.model.njoints)]
        fext[self.last] = self.data.oMi[self.last].actInv(f_world)
        return fext


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plant_pin")
    return {name: (robot, Peer(robot, urdf))
            for name, (robot, urdf) in chains.write_models(tmp).items()}


NAMES = ["irb6620", "random7_prismatic", "random24"]


def states(robot, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(STATES):
        yield chains.random_state(robot, rng)


@pytest.mark.parametrize("name", NAMES)
def test_inverse_dynamics_mass_matrix_bias(models, name):
    robot, peer = models[name]
    m, d = peer.model, peer.data
    for q, qd, qdd, _, _ in states(robot, 1):
        assert_rel(robot.inverse_dynamics(q, qd, qdd), pin.rnea(m, d, q, qd, qdd), "tau")
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert_rel(robot.mass_matrix(q), M, "M")
        assert_rel(robot.bias_forces(q, qd), pin.nonLinearEffects(m, d, q, qd), "C")
        assert_rel(robot.gravity_torques(q), pin.computeGeneralizedGravity(m, d, q), "g")


@pytest.mark.parametrize("name", NAMES)
def test_forward_dynamics(models, name):
    robot, peer = models[name]
    for q, qd, _, tau, _ in states(robot, 2):
        assert_rel(robot.forward_dynamics(q, qd, tau), pin.aba(peer.model, peer.data, q, qd, tau),
                   "qdd")


@pytest.mark.parametrize("name", NAMES)
def test_tip_wrench(models, name):
    robot, peer = models[name]
    m, d = peer.model, peer.data
    for q, qd, qdd, tau, f_tip in states(robot, 3):
        fext = peer.fext(q, f_tip)
        assert_rel(robot.inverse_dynamics(q, qd, qdd, f_tip), pin.rnea(m, d, q, qd, qdd, fext),
                   "tau with f_tip")
        assert_rel(robot.forward_dynamics(q, qd, tau, f_tip),
                   pin.aba(m, d, q, qd, tau, fext), "qdd with f_tip")


@pytest.mark.parametrize("name", NAMES)
def test_kinematics_and_jacobian(models, name):
    robot, peer = models[name]
    m, d = peer.model, peer.data
    for q, qd, _, _, _ in states(robot, 4):
        pin.framesForwardKinematics(m, d, q)
        assert_rel(robot.tip_pose(q), d.oMf[peer.flange].homogeneous, "flange pose")
        frames = robot.forward_kinematics(q)
        for k in range(robot.dof):
            assert_rel(frames[k], d.oMi[k + 1].homogeneous, f"body {k} pose")
        assert_rel(frames[-1], d.oMf[peer.flange].homogeneous, "flange pose (fk)")
        J = pin.computeFrameJacobian(m, d, q, peer.flange, pin.LOCAL_WORLD_ALIGNED)
        J = np.vstack([J[3:], J[:3]])  # pin: [linear; angular], ours: [angular; linear]
        assert_rel(robot.jacobian(q), J, "J")
        assert_rel(robot.tip_twist(q, qd), J @ qd, "tip twist")


@pytest.mark.parametrize("name", NAMES)
def test_regressor(models, name):
    robot, peer = models[name]
    m, d = peer.model, peer.data
    n = robot.dof
    pi_pin = np.concatenate([m.inertias[j].toDynamicParameters() for j in range(1, n + 1)])
    cols = np.concatenate([10 * k + np.array(PIN_ORDER) for k in range(n)])
    assert_rel(robot.inertial_parameters, pi_pin[cols], "inertial parameters")
    for q, qd, qdd, _, _ in states(robot, 5):
        Y = pin.computeJointTorqueRegressor(m, d, q, qd, qdd)
        assert_rel(robot.regressor(q, qd, qdd), Y[:, cols], "Y")


def test_payload_matches_pin(tmp_path):
    """The payload goes to URDF as a fixed link; pin merges it into the last body."""
    robot = chains.random_chain(6, seed=11, payload=True)
    peer = Peer(robot, robot.to_urdf(tmp_path / "payload.urdf"))
    for q, qd, qdd, tau, _ in states(robot, 6):
        assert_rel(robot.inverse_dynamics(q, qd, qdd),
                   pin.rnea(peer.model, peer.data, q, qd, qdd), "tau with payload")
        assert_rel(robot.forward_dynamics(q, qd, tau),
                   pin.aba(peer.model, peer.data, q, qd, tau), "qdd with payload")

