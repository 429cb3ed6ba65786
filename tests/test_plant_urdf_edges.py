"""URDF corner cases: joint frames near gimbal lock, mimic joints, a bad metadata comment."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from plant import Robot
from plant.robot import rotation_rpy, rpy_from_rotation


def test_rpy_round_trip_is_exact_near_gimbal_lock():
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(500):
        pitch = np.pi / 2 * rng.choice([-1, 1]) - rng.choice([0, 1e-13, 1e-10, 1e-8, 1e-5])
        R = rotation_rpy((rng.uniform(-np.pi, np.pi), pitch, rng.uniform(-np.pi, np.pi)))
        R = R + 1e-16 * rng.normal(size=(3, 3))  # rounding noise of a composed frame
        R = Rotation.from_matrix(R).as_matrix()
        worst = max(worst, np.abs(rotation_rpy(rpy_from_rotation(R)) - R).max())
    assert worst < 1e-14, worst


def test_robot_with_near_lock_joint_frame_round_trips(tmp_path):
    R = rotation_rpy((0.3, np.pi / 2 - 3e-11, -1.1))
    r = Robot(name="lock", link_names=["a", "b"], joint_names=["j1", "j2"],
              joint_types=["revolute", "revolute"], joint_origin=[[0, 0, 0.1], [0.2, 0, 0]],
              joint_rotation=[np.eye(3), R], axis=[[0, 0, 1], [0, 1, 0]], mass=[2.0, 1.0],
              com=[[0.1, 0, 0], [0.05, 0, 0]], inertia=[np.eye(3) * 0.1, np.eye(3) * 0.05],
              tip_origin=[0.1, 0, 0])
    back = Robot.from_urdf(r.to_urdf(tmp_path / "lock.urdf"))
    q = np.array([0.4, -0.7])
    np.testing.assert_allclose(back.tip_pose(q), r.tip_pose(q), atol=1e-14)


URDF_MIMIC = """<robot name="m">
  <link name="base"/><link name="a"><inertial><mass value="1"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <link name="b"><inertial><mass value="1"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/>
    <mimic joint="j1" multiplier="2"/></joint>
</robot>"""


def test_mimic_joint_is_rejected(tmp_path):
    p = tmp_path / "m.urdf"
    p.write_text(URDF_MIMIC)
    with pytest.raises(ValueError, match="joint 'j2' on the chain from 'base' to 'b' mimics "
                                         "joint 'j1'.*lock it \\(lock=\\{'j2': value\\}\\)"):
        Robot.from_urdf(p)
    # Locked as the message says, it is a 1-joint chain.
    assert Robot.from_urdf(p, tip="b", lock={"j2": 0.5}).joint_names == ["j1"]


def test_bad_metadata_comment_is_a_clear_error(tmp_path):
    p = Robot.irb6620().to_urdf(tmp_path / "irb.urdf")
    text = p.read_text()
    start = text.index('"armature"')
    end = text.index("}", start) + 1
    p.write_text(text[:start] + '"armature": 5' + text[end:])
    with pytest.raises(ValueError, match="armature must be a list of 6 numbers"):
        Robot.from_urdf(p)


def test_written_urdf_reloads_with_a_shorter_chain_keeping_armature(tmp_path):
    # armature is stored by joint name: a tip before the last joint keeps its joints' values
    import numpy as np

    from plant import Robot

    robot = Robot.irb6620()._replace(armature=np.linspace(0.1, 0.6, 6))
    path = tmp_path / "arm.urdf"
    robot.to_urdf(path)
    short = Robot.from_urdf(path, tip="wrist_housing", lock={"joint_6": 0.5})
    assert short.joint_names == ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5"]
    np.testing.assert_array_equal(short.armature, np.asarray(robot.armature)[:5])
