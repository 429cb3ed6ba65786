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


# ---------------------------------------------------------------- merged-body checks: a
# fixed link is checked as part of the body it merges into, and a vendor-style placeholder
# inertia (1e-8 everywhere) on it is named in a warning, not a reason to refuse the robot.

def _arm_with_fixed_link(fixed_inertial: str) -> str:
    return f"""<robot name="vendor">
  <link name="base"/>
  <link name="arm"><inertial><origin xyz="0 0 0.1"/><mass value="2"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.15"/></inertial></link>
  <link name="flange">{fixed_inertial}</link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
  <joint name="flange_joint" type="fixed"><parent link="arm"/><child link="flange"/>
    <origin xyz="0.1 0 0.5" rpy="0 0 1.5707963267948966"/></joint>
</robot>"""


def _inertial(mass: float, com: tuple, I6: tuple) -> str:
    ixx, ixy, ixz, iyy, iyz, izz = I6
    return (f'<inertial><origin xyz="{com[0]} {com[1]} {com[2]}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" '
            f'izz="{izz}"/></inertial>')


def _parallel_axis_sum(parts: list[tuple[float, np.ndarray, np.ndarray]]
                       ) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, CoM and inertia about the CoM of rigidly joined parts (each in the body's
    frame), by Steiner's theorem."""
    m = sum(p[0] for p in parts)
    c = sum(p[0] * p[1] for p in parts) / m
    inertia = np.zeros((3, 3))
    for mi, ci, Ii in parts:
        d = ci - c
        inertia += Ii + mi * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, inertia


@pytest.mark.parametrize("fixed", [
    (1e-8, (0.0, 0.0, 0.0), (1e-8,) * 6),          # the vendor's placeholder
    (0.5, (0.02, 0.0, 0.01), (1e-3, 0, 0, 1e-3, 0, 5e-3)),  # inconsistent alone (triangle)
])
def test_fixed_link_checked_on_the_merged_body(tmp_path, fixed):
    mass, com, I6 = fixed
    path = tmp_path / "vendor.urdf"
    path.write_text(_arm_with_fixed_link(_inertial(mass, com, I6)))
    placeholder = mass <= 1e-6
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        robot = Robot.from_urdf(path)
    named = [str(w.message) for w in caught if "'flange'" in str(w.message)]
    assert len(named) == (1 if placeholder else 0), [str(w.message) for w in caught]
    if placeholder:
        assert "placeholder" in named[0]
        assert any("'flange'" in w and "placeholder" in w for w in robot.source.warnings)
    ixx, ixy, ixz, iyy, iyz, izz = I6
    I_flange = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p = np.array([0.1, 0.0, 0.5])
    want = _parallel_axis_sum([
        (2.0, np.array([0.0, 0.0, 0.1]), np.diag([0.1, 0.2, 0.15])),
        (mass, p + Rz @ np.array(com), Rz @ I_flange @ Rz.T)])
    link = robot.link(0)
    assert link["mass"] == pytest.approx(want[0], rel=1e-15)
    np.testing.assert_allclose(link["com"], want[1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(link["inertia"], want[2], rtol=1e-12, atol=1e-15)


def test_inconsistent_merged_body_is_refused_naming_it(tmp_path):
    path = tmp_path / "bad.urdf"
    path.write_text(_arm_with_fixed_link(_inertial(1.0, (0, 0, 0), (1, 0, 0, 1, 0, 50))))
    with pytest.raises(ValueError) as info:
        Robot.from_urdf(path)
    text = str(info.value)
    assert "joint 'j1'" in text and "'flange'" in text and "triangle" in text, text
