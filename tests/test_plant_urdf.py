"""URDF reading and writing: exact round trips, fixed-joint merging checked against
Pinocchio's own URDF parser, limits and friction, and every reader error."""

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


def assert_same_robot(a: Robot, b: Robot, tol: float = 1e-12) -> None:
    da, db = a.description(), b.description()
    for key, value in da.items():
        x, y = np.asarray(value, float), np.asarray(db[key], float)
        assert x.shape == y.shape, key
        scale = max(1.0, float(np.max(np.abs(x)))) if x.size else 1.0
        assert np.max(np.abs(x - y), initial=0.0) <= tol * scale, key
    assert (a.name, a.link_names, a.joint_names, a.joint_types) == \
        (b.name, b.link_names, b.joint_names, b.joint_types)
    for field in ("position", "velocity", "torque"):
        np.testing.assert_array_equal(getattr(a.joint_limits, field),
                                      getattr(b.joint_limits, field))
    assert a.provenance == b.provenance


def test_round_trip_irb6620(tmp_path):
    robot = Robot.irb6620()
    back = Robot.from_urdf(robot.to_urdf(tmp_path / "irb.urdf"))
    assert_same_robot(robot, back)
    q = np.linspace(-1, 1, 6)
    np.testing.assert_allclose(back.inverse_dynamics(q, q, q), robot.inverse_dynamics(q, q, q),
                               rtol=1e-12, atol=1e-9)


def test_round_trip_everything(tmp_path):
    """Prismatic joint, payload, friction, armature, odd gravity, and infinite limits
    (a continuous joint, an unlimited slider, no torque or speed limit)."""
    base = chains.random_chain(7, seed=3, prismatic=(2,), payload=True)
    n = base.dof
    pos = base.joint_limits.position.copy()
    pos[0] = (-np.inf, np.inf)  # continuous
    pos[2] = (-np.inf, np.inf)  # unlimited prismatic
    vel = base.joint_limits.velocity.copy()
    vel[4] = np.inf
    tor = base.joint_limits.torque.copy()
    tor[5] = np.inf
    robot = base._replace(
        viscous=np.linspace(0.0, 3.0, n), coulomb=np.linspace(1.0, 0.0, n),
        armature=np.linspace(0.1, 0.7, n), gravity=(1.0, -2.0, -9.0),
        position_limits=pos, velocity_limits=vel, torque_limits=tor,
        provenance={"note": "a -- b", "units": "SI"},
    )
    path = robot.to_urdf(tmp_path / "all.urdf")
    text = path.read_text()
    assert 'type="continuous"' in text and 'name="payload"' in text and 'name="flange"' in text
    back = Robot.from_urdf(path)
    assert_same_robot(robot, back)
    assert back.payload.mass == robot.payload.mass
    np.testing.assert_allclose(back.payload.com, robot.payload.com, rtol=0, atol=1e-15)
    np.testing.assert_allclose(back.payload.inertia, robot.payload.inertia, rtol=0, atol=1e-15)
    # A second round trip drifts no further (rpy <-> rotation is the only rounding).
    assert_same_robot(Robot.from_urdf(back.to_urdf(tmp_path / "again.urdf")), robot)


HANDMADE = """<?xml version="1.0"?>
<robot name="handmade">
  <link name="world"/>
  <joint name="world_to_base" type="fixed">
    <parent link="world"/><child link="base_link"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.1 0.2 0.3"/>
  </joint>
  <link name="base_link">
    <inertial><mass value="10"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/>
    </inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base_link"/><child link="l1"/>
    <origin xyz="0 0 0.4" rpy="0 0 0.5"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2.5" effort="100" velocity="2"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>
  <link name="l1">
    <inertial>
      <origin xyz="0.05 0.02 0.1" rpy="0.3 -0.2 0.7"/>
      <mass value="4.0"/>
      <inertia ixx="0.05" ixy="0.001" ixz="-0.002" iyy="0.04" iyz="0.003" izz="0.03"/>
    </inertial>
  </link>
  <joint name="l1_to_bracket" type="fixed">
    <parent link="l1"/><child link="bracket"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 0 0"/>
  </joint>
  <link name="bracket">
    <inertial>
      <origin xyz="0.0 0.03 0.0"/>
      <mass value="1.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.008"/>
    </inertial>
  </link>
  <joint name="j2" type="prismatic">
    <parent link="bracket"/><child link="l2"/>
    <origin xyz="0 0.1 0" rpy="0 0.4 0"/><axis xyz="1 1 0"/>
    <limit lower="-0.5" upper="0.5" effort="200" velocity="1"/>
  </joint>
  <link name="l2">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.06"/>
    </inertial>
  </link>
  <joint name="j3" type="revolute">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.4 0 0" rpy="-0.5 0.1 0.2"/><axis xyz="0.3 -0.5 0.8"/>
    <limit lower="-3" upper="3" effort="50" velocity="3"/>
  </joint>
  <link name="l3">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <joint name="l3_to_tool0" type="fixed">
    <parent link="l3"/><child link="tool0"/>
    <origin xyz="0 0 0.25" rpy="0 1.0 0"/>
  </joint>
  <link name="tool0">
    <inertial>
      <origin xyz="0.01 0 0.03" rpy="0.2 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="tool0_to_tcp" type="fixed">
    <parent link="tool0"/><child link="tcp"/>
    <origin xyz="0 0 0.12" rpy="0 0 0.5"/>
  </joint>
  <link name="tcp"/>
  <transmission name="t1"><joint name="j1"/></transmission>
</robot>
"""


def write(tmp_path: Path, text: str, name: str = "robot.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_fixed_joints_merged_like_pinocchio(tmp_path):
    """Base links, a fixed bracket between two joints, fixed links after the last joint,
    rotated inertial frames: the dynamics must equal Pinocchio's reading of the file."""
    import pinocchio as pin
    path = write(tmp_path, HANDMADE)
    robot = Robot.from_urdf(path, tip="tcp")
    assert robot.dof == 3 and robot.joint_types == ["revolute", "prismatic", "revolute"]
    assert robot.link_names == ["l1", "l2", "l3"]
    assert robot.joint_names == ["j1", "j2", "j3"]
    rigid = robot._replace(viscous=None, coulomb=None)  # pin's rnea has no friction
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    tcp, tool0 = model.getFrameId("tcp"), model.getFrameId("tool0")
    at_tool0 = Robot.from_urdf(path)  # REP-199: the flange is tool0 unless tip= says
    assert at_tool0.tip_name == "tool0" and robot.tip_name == "tcp"
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, qd, qdd = rng.uniform(-0.4, 0.4, 3), rng.normal(size=3), rng.normal(size=3)
        tau = pin.rnea(model, data, q, qd, qdd)
        np.testing.assert_allclose(rigid.inverse_dynamics(q, qd, qdd), tau, rtol=1e-10,
                                   atol=1e-10 * np.max(np.abs(tau)))
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(rigid.mass_matrix(q), M, rtol=1e-10, atol=1e-12)
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(robot.tip_pose(q), data.oMf[tcp].homogeneous, atol=1e-13)
        np.testing.assert_allclose(at_tool0.tip_pose(q), data.oMf[tool0].homogeneous,
                                   atol=1e-13)
        np.testing.assert_allclose(at_tool0.mass_matrix(q), robot.mass_matrix(q), atol=1e-14)


def test_limits_and_friction_are_read(tmp_path):
    robot = Robot.from_urdf(write(tmp_path, HANDMADE))
    lim = robot.joint_limits
    np.testing.assert_array_equal(lim.position, [[-2, 2.5], [-0.5, 0.5], [-3, 3]])
    np.testing.assert_array_equal(lim.velocity, [2, 1, 3])
    np.testing.assert_array_equal(lim.torque, [100, 200, 50])
    viscous, coulomb = robot.friction
    np.testing.assert_array_equal(viscous, [0.5, 0, 0])
    np.testing.assert_array_equal(coulomb, [0.2, 0, 0])
    np.testing.assert_array_equal(robot.gravity, [0, 0, -9.81])  # no soacosim comment
    assert robot.name == "handmade"


def test_continuous_and_missing_limits(tmp_path):
    text = HANDMADE.replace('type="revolute">\n    <parent link="base_link"/>',
                            'type="continuous">\n    <parent link="base_link"/>')
    text = text.replace('<limit lower="-3" upper="3" effort="50" velocity="3"/>',
                        '<limit lower="-3" upper="3" effort="0" velocity="0"/>')
    robot = Robot.from_urdf(write(tmp_path, text))
    assert robot.joint_types[0] == "revolute"
    np.testing.assert_array_equal(robot.joint_limits.position[0], [-np.inf, np.inf])
    # effort = velocity = 0 is how many exporters say "not given".
    assert np.isinf(robot.joint_limits.torque[2]) and np.isinf(robot.joint_limits.velocity[2])


def fails(tmp_path, text: str, *patterns: str, **kwargs) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        Robot.from_urdf(path, **kwargs)
    msg = str(info.value)
    assert str(path) in msg, msg
    for p in patterns:
        assert p in msg, f"{p!r} not in {msg!r}"


def test_fixed_branch_is_a_frame(tmp_path):
    """A fixed link off the chain (a camera) is merged and stays a frame."""
    import pinocchio as pin
    text = HANDMADE.replace("</robot>", """
  <link name="camera"><inertial><origin xyz="0.01 0.02 0.03"/><mass value="0.3"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <joint name="camera_mount" type="fixed">
    <parent link="l2"/><child link="camera"/><origin xyz="0.1 0.2 0.3" rpy="0.3 0.2 0.1"/>
  </joint>
</robot>""")
    path = write(tmp_path, text)
    robot = Robot.from_urdf(path)
    assert "camera" in robot.frames
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    q = np.array([0.3, -0.2, 0.7])
    pin.framesForwardKinematics(model, data, q)
    np.testing.assert_allclose(robot.frame_pose(q, "camera"),
                               data.oMf[model.getFrameId("camera")].homogeneous, atol=1e-14)
    M = pin.crba(model, data, q)
    np.testing.assert_allclose(robot.mass_matrix(q), np.triu(M) + np.triu(M, 1).T,
                               rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("jtype", ["floating", "planar"])
def test_unsupported_joint(tmp_path, jtype):
    fails(tmp_path, HANDMADE.replace('name="j2" type="prismatic"', f'name="j2" type="{jtype}"'),
          "joint 'j2'", jtype)


def test_unknown_joint_type(tmp_path):
    fails(tmp_path, HANDMADE.replace('name="j2" type="prismatic"', 'name="j2" type="helical"'),
          "joint 'j2'", "unknown joint type 'helical'")


def test_missing_links(tmp_path):
    fails(tmp_path, HANDMADE.replace('<child link="l2"/>', '<child link="l9"/>'),
          "joint 'j2'", "child link 'l9' is not defined")
    fails(tmp_path, HANDMADE.replace('<parent link="l2"/>', '<parent link="l8"/>'),
          "joint 'j3'", "parent link 'l8' is not defined")
    fails(tmp_path, HANDMADE.replace('<parent link="l2"/>', ''), "joint 'j3'", "<parent")


def test_zero_axis(tmp_path):
    fails(tmp_path, HANDMADE.replace('<axis xyz="1 1 0"/>', '<axis xyz="0 0 0"/>'),
          "joint 'j2'", "axis has zero length")


@pytest.mark.parametrize(("old", "new", "what"), [
    ('<mass value="3.0"/>', '<mass value="-3.0"/>', "mass must be finite and >= 0"),
    ('ixx="0.02" ixy="0" ixz="0" iyy="0.06"', 'ixx="-0.02" ixy="0" ixz="0" iyy="0.06"',
     "<inertia> ixx = -0.02 is negative"),
    ('ixx="0.02" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.06"',
     'ixx="0.02" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.09"', "triangle inequality"),
])
def test_non_physical_inertia(tmp_path, old, new, what):
    assert old in HANDMADE
    fails(tmp_path, HANDMADE.replace(old, new), "link 'l2'", what)


def test_malformed_xml(tmp_path):
    fails(tmp_path, HANDMADE.replace("</robot>", ""), "malformed XML")
    fails(tmp_path, "<model/>", "expected <robot>")


@pytest.mark.parametrize(("old", "new", "what"), [
    ('<origin xyz="0 0.1 0" rpy="0 0.4 0"/>', '<origin xyz="0 0.1.0 0" rpy="0 0.4 0"/>',
     "joint 'j2' origin xyz"),
    ('<origin xyz="0 0.1 0" rpy="0 0.4 0"/>', '<origin xyz="0 0.1" rpy="0 0.4 0"/>',
     "joint 'j2' origin xyz"),
    ('<axis xyz="1 1 0"/>', '<axis xyz="1 one 0"/>', "joint 'j2' axis"),
    ('<mass value="3.0"/>', '<mass value="three"/>', "link 'l2' mass"),
    ('<mass value="3.0"/>', '<mass value="nan"/>', "link 'l2' mass"),
    ('effort="200"', 'effort="2e"', "joint 'j2' limit"),
    ('damping="0.5"', 'damping="x"', "joint 'j1' dynamics"),
    ('iyy="0.06" iyz="0" izz="0.06"', 'iyy="0.06" iyz="0"', "link 'l2' inertia"),
])
def test_numbers_that_do_not_parse(tmp_path, old, new, what):
    assert old in HANDMADE
    fails(tmp_path, HANDMADE.replace(old, new), what)


def test_chain_structure_errors(tmp_path):
    fails(tmp_path, HANDMADE.replace('<link name="tcp"/>', '<link name="tcp"/><link name="tcp"/>'),
          "link 'tcp' is defined twice")
    # Two roots: a link nothing connects to.
    fails(tmp_path, HANDMADE.replace("</robot>", '<link name="stray"/></robot>'), "root link")
    fixed_only = HANDMADE
    for j in ("j1", "j3"):
        fixed_only = fixed_only.replace(f'name="{j}" type="revolute"', f'name="{j}" type="fixed"')
    fixed_only = fixed_only.replace('name="j2" type="prismatic"', 'name="j2" type="fixed"')
    fails(tmp_path, fixed_only, "no movable")
    fails(tmp_path, HANDMADE, "tip 'nowhere' is not a link", tip="nowhere")
    fails(tmp_path, HANDMADE, "tip 'base_link'", "no movable", tip="base_link")
    fails(tmp_path, HANDMADE, "base 'l9' is not a link", base="l9")
    fails(tmp_path, HANDMADE, "tip 'l1' is not outboard of base 'l2'", base="l2", tip="l1")


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        Robot.from_urdf(tmp_path / "nope.urdf")


def test_robot_info_warnings_and_unlimited(tmp_path, capsys):
    """`soacosim robot info`: a non-unit axis, a zero range, a link with geometry but no
    inertia, and a <limit> without effort/velocity shown as unlimited."""
    import json

    from cosim.cli import main

    text = HANDMADE.replace('<limit lower="-3" upper="3" effort="50" velocity="3"/>',
                            '<limit lower="-3" upper="3"/>')
    text = text.replace('<limit lower="-0.5" upper="0.5" effort="200" velocity="1"/>',
                        '<limit lower="0.25" upper="0.25" effort="200" velocity="1"/>')
    text = text.replace('<link name="tcp"/>', '<link name="tcp"><visual><geometry>'
                        '<sphere radius="0.01"/></geometry></visual></link>')
    path = write(tmp_path, text)
    assert main(["robot", "info", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    j3 = doc["joints"][2]
    assert j3["torque_limit"] == "unlimited" and j3["velocity_limit"] == "unlimited"
    assert doc["tip"] == "tool0" and doc["base_links"] == ["world", "base_link"]
    warnings = "\n".join(doc["warnings"])
    assert "joint 'j2': axis [1.0, 1.0, 0.0] is not a unit vector" in warnings
    assert "joint 'j2': zero range [0.25, 0.25]" in warnings
    assert "link 'tcp' has geometry but no <inertial>" in warnings
    assert main(["robot", "info", str(path), "--tip", "tcp"]) == 0
    out = capsys.readouterr().out
    assert "warning: joint 'j2': zero range" in out and "unlimited" in out
    assert "merged into l3: tool0" in out
