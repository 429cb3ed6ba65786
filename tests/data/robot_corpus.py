"""Real robot descriptions (the example-robot-data wheel, a test dependency) and their
comparison with Pinocchio on the same model. Imported by tests/test_plant_real_robots.py
and bench/robots.py.

Each entry is loaded with `Robot.from_urdf(file, **kwargs)`; Pinocchio reads the same file
(`buildModelFromUrdf`, mimic joints as independent joints) and locks every joint that is not
on our chain at the value we locked it at (`buildReducedModel`), so both sides are the same
model by construction of two independent programs.
"""

from __future__ import annotations

import tempfile
import warnings
import xml.etree.ElementTree as ET
from importlib.metadata import distribution
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from plant import Robot

ROBOTS = Path(str(distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots")))

# name -> (file under ROBOTS, from_urdf keyword arguments)
CORPUS: dict[str, tuple[str, dict[str, Any]]] = {
    "ur3": ("ur_description/urdf/ur3_robot.urdf", {}),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", {}),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", {}),
    "panda": ("panda_description/urdf/panda.urdf",
              {"tip": "panda_hand_tcp", "lock": {"panda_finger_joint1": 0.02}}),
    "kinova_j2s6s200": ("kinova_description/robots/kinova.urdf",
                        {"tip": "j2s6s200_end_effector"}),
    "talos_left_arm": ("talos_data/robots/talos_left_arm.urdf",
                       {"tip": "gripper_left_fingertip_3_link",
                        "lock": {"gripper_left_joint": -0.5}}),
    "so101": ("so_arm_description/urdf/so101.urdf",
              {"tip": "gripper_frame_link", "lock": {"gripper": 0.5}}),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", {}),
    "z1": ("z1_description/urdf/z1.urdf", {"tip": "gripperStator"}),
    "baxter_right_arm": ("baxter_description/urdf/baxter.urdf", {"tip": "right_gripper"}),
    "tiago_arm": ("tiago_description/robots/tiago.urdf", {"tip": "arm_tool_link"}),
    "double_pendulum": ("double_pendulum_description/urdf/double_pendulum.urdf", {}),
    # Arms of humanoids and mobile manipulators: everything off the chain locked.
    "talos_full_left_arm": ("talos_data/robots/talos_full_v2.urdf", {"tip": "arm_left_7_link"}),
    "g1_left_arm": ("g1_description/urdf/g1_29dof_rev_1_0.urdf", {"tip": "left_rubber_hand"}),
    "icub_right_arm": ("icub_description/robots/icub.urdf", {"tip": "r_hand"}),
    "romeo_right_arm": ("romeo_description/urdf/romeo.urdf", {"tip": "r_wrist"}),
    "anymal_kinova": ("anymal_b_simple_description/robots/anymal-kinova.urdf",
                      {"tip": "j2s6s200_end_effector"}),
    # Vendor inertias against the triangle inequality (PR2's sensor mount and stereo head,
    # an Allegro finger link): repaired; Pinocchio gets the same repaired values.
    "pr2_right_arm": ("pr2_description/urdf/pr2.urdf",
                      {"tip": "r_gripper_palm_link", "repair_inertia": True}),
    "allegro_index": ("allegro_hand_description/urdf/allegro_right_hand.urdf",
                      {"tip": "link_3.0_tip", "repair_inertia": True}),
}

TOL = 1e-9
QUANTITIES = ("tau", "M", "qdd", "frame poses", "flange J", "frame J")


def load(name: str) -> Robot:
    file, kwargs = CORPUS[name]
    with warnings.catch_warnings():  # the repairs are expected (and tested) here
        warnings.simplefilter("ignore", UserWarning)
        return Robot.from_urdf(ROBOTS / file, **kwargs)


def with_repairs(urdf: Path, repairs: dict[str, Any]) -> Path:
    """A copy of `urdf` with the repaired link inertias written in (for Pinocchio)."""
    if not repairs:
        return urdf
    tree = ET.parse(urdf)
    for link in tree.getroot().findall("link"):
        if link.get("name") in repairs:
            after = np.array(repairs[link.get("name")]["after"])
            el = link.find("inertial/inertia")
            for key, (i, j) in {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1),
                                "iyz": (1, 2), "izz": (2, 2)}.items():
                el.set(key, repr(float(after[i, j])))
    out = Path(tempfile.mkdtemp(prefix="repaired_")) / urdf.name
    tree.write(out)
    return out


def cli_args(name: str) -> list[str]:
    """The `soacosim fmu build` / `robot info` options for a corpus entry."""
    file, kwargs = CORPUS[name]
    args = [str(ROBOTS / file)]
    if "tip" in kwargs:
        args += ["--tip", kwargs["tip"]]
    for j, v in kwargs.get("lock", {}).items():
        args += ["--lock", f"{j}={v!r}"]
    if kwargs.get("repair_inertia"):
        args.append("--repair-inertia")
    return args


class Reduced:
    """Pinocchio's model of the same file with our locked joints locked at our values."""

    def __init__(self, robot: Robot, urdf: Path) -> None:
        full = pin.buildModelFromUrdf(str(with_repairs(urdf, robot.inertia_repairs)))
        q_ref = pin.neutral(full)
        lock_ids = []
        locked = robot.locked
        for jid in range(1, full.njoints):
            name = full.names[jid]
            if name in robot.joint_names:
                continue
            assert name in locked, f"pin joint {name} neither on our chain nor locked"
            j = full.joints[jid]
            v = locked[name]
            if j.nq == 2:  # continuous: (cos, sin)
                q_ref[j.idx_q:j.idx_q + 2] = [np.cos(v), np.sin(v)]
            else:
                q_ref[j.idx_q] = v
            lock_ids.append(jid)
        self.model = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else full
        self.model.gravity = pin.Motion(np.asarray(robot.gravity, float), np.zeros(3))
        assert list(self.model.names)[1:] == robot.joint_names
        self.data = self.model.createData()
        self.nq2 = [self.model.joints[j].nq == 2 for j in range(1, self.model.njoints)]
        self.tip = self.model.getFrameId(robot.tip_name, pin.BODY)
        assert self.tip < self.model.nframes, robot.tip_name

    def q(self, q: np.ndarray) -> np.ndarray:
        out = []
        for k, two in enumerate(self.nq2):
            out += [np.cos(q[k]), np.sin(q[k])] if two else [q[k]]
        return np.array(out)


def random_state(robot: Robot, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    lim = robot.joint_limits.position
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
    n = robot.dof
    scale = np.abs(robot.gravity_torques(rng.uniform(lo, hi))).max() + 1.0
    return (rng.uniform(lo, hi), rng.normal(size=n), rng.normal(size=n),
            scale * rng.normal(size=n))


def compare(robot: Robot, urdf: Path, states: int = 50, seed: int = 0) -> dict[str, float]:
    """Worst relative difference (max |ours - pin| / max |pin| per state) of each quantity
    over `states` random states. Friction is left out: Pinocchio's algorithms have none."""
    rigid = robot._replace(viscous=None, coulomb=None)
    peer = Reduced(robot, urdf)
    m, d = peer.model, peer.data
    frames = [(f, m.getFrameId(f, pin.BODY)) for f in robot.frames]
    missing = [f for f, i in frames if i >= m.nframes]
    assert not missing, f"frames unknown to Pinocchio: {missing}"
    worst = dict.fromkeys(QUANTITIES, 0.0)

    def rel(key: str, ours: np.ndarray, ref: np.ndarray) -> None:
        err = float(np.max(np.abs(ours - ref)) / max(np.max(np.abs(ref)), 1e-300))
        worst[key] = max(worst[key], err)

    rng = np.random.default_rng(seed)
    for _ in range(states):
        q, qd, qdd, tau = random_state(robot, rng)
        qp = peer.q(q)
        rel("tau", rigid.inverse_dynamics(q, qd, qdd), pin.rnea(m, d, qp, qd, qdd))
        M = pin.crba(m, d, qp)
        rel("M", rigid.mass_matrix(q), np.triu(M) + np.triu(M, 1).T)
        rel("qdd", rigid.forward_dynamics(q, qd, tau), pin.aba(m, d, qp, qd, tau))
        pin.framesForwardKinematics(m, d, qp)
        poses = np.array([robot.frame_pose(q, f) for f, _ in frames])
        rel("frame poses", poses, np.array([d.oMf[i].homogeneous for _, i in frames]))
        pin.computeJointJacobians(m, d, qp)
        J = pin.getFrameJacobian(m, d, peer.tip, pin.LOCAL_WORLD_ALIGNED)
        J = np.vstack([J[3:], J[:3]])  # pin: [linear; angular], ours: [angular; linear]
        rel("flange J", robot.jacobian(q), J)
        rel("frame J", robot.frame_jacobian(q, robot.tip_name), J)
    return worst
