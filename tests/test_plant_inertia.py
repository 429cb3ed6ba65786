"""Inertia from geometry (closed forms of a box, a cylinder and an STL mesh the test writes),
the nearest consistent inertia (against a brute-force minimization), the URDF errors that
name what to change, point payloads (against Pinocchio) and singular models (an error naming
the link, never NaN)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from cosim.scenario import load
from plant import Robot
from plant.inertia import check_link_inertia, nearest_consistent
from plant.robot import rotation_rpy

LIMIT = '<limit lower="-2" upper="2" effort="10" velocity="1"/>'


def urdf(links: str, joints: str, name: str = "t") -> str:
    return f'<robot name="{name}"><link name="base"/>{links}{joints}</robot>'


def joint(name: str, parent: str, child: str, extra: str = "", jtype: str = "revolute",
          xyz: str = "0 0 0.1", axis: str = "0 1 0") -> str:
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}"/><axis xyz="{axis}"/>{LIMIT}{extra}'
            "</joint>")


def inertial(mass: float = 1.0, ixx: float = 0.01, iyy: float = 0.01, izz: float = 0.01,
             xyz: str = "0 0 0", rpy: str = "0 0 0") -> str:
    return (f'<inertial><origin xyz="{xyz}" rpy="{rpy}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>'
            "</inertial>")


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.urdf"
    p.write_text(text)
    return p


# ---------------------------------------------------------------------- estimates
BOX = (0.25, 0.125, 0.5)
BOX_AT, BOX_RPY = np.array([0.0625, -0.03125, 0.125]), (0.3, -0.2, 0.5)
CYL_R, CYL_L, CYL_AT, CYL_RPY = 0.05, 0.4, np.array([0.0, 0.0, 0.2]), (1.2, 0.1, 0.0)
MESH_BOX, MESH_AT = (0.25, 0.5, 0.125), np.array([0.125, 0.0, -0.0625])


def box_inertia(a: float, b: float, c: float, m: float) -> np.ndarray:
    return m / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])


def write_ascii_stl(path: Path, size, centre) -> None:
    """A closed box as 12 outward-facing triangles (the test's own writer)."""
    half = np.asarray(size) / 2.0
    corners = np.array(list(itertools.product((-1, 1), repeat=3))) * half + centre
    lines = ["solid box"]
    for axis, sign in itertools.product(range(3), (-1, 1)):
        face = [c for c in corners if np.isclose((c - centre)[axis], sign * half[axis])]
        others = [i for i in range(3) if i != axis]
        face.sort(key=lambda c: math.atan2(c[others[1]] - centre[others[1]],
                                           c[others[0]] - centre[others[0]]))
        for tri in ((face[0], face[1], face[2]), (face[0], face[2], face[3])):
            normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            if normal[axis] * sign < 0:
                tri = (tri[0], tri[2], tri[1])
                normal = -normal
            normal = normal / np.linalg.norm(normal)
            lines.append("facet normal " + " ".join(repr(float(x)) for x in normal))
            lines.append("outer loop")
            lines += ["vertex " + " ".join(repr(float(x)) for x in v) for v in tri]
            lines += ["endloop", "endfacet"]
    lines.append("endsolid box")
    path.write_text("\n".join(lines) + "\n")


def geometry_urdf(tmp_path: Path) -> Path:
    mesh_dir = tmp_path / "pkgs" / "testpkg" / "meshes"
    mesh_dir.mkdir(parents=True)
    write_ascii_stl(mesh_dir / "box.stl", MESH_BOX, MESH_AT)
    rpy = " ".join(map(str, BOX_RPY))
    links = (
        f'<link name="l1"><collision><origin xyz="{" ".join(map(str, BOX_AT))}" rpy="{rpy}"/>'
        f'<geometry><box size="{" ".join(map(str, BOX))}"/></geometry></collision>'
        '<visual><geometry><sphere radius="5"/></geometry></visual></link>'
        f'<link name="l2"><visual><origin xyz="{" ".join(map(str, CYL_AT))}" '
        f'rpy="{" ".join(map(str, CYL_RPY))}"/><geometry><cylinder radius="{CYL_R}" '
        f'length="{CYL_L}"/></geometry></visual></link>'
        '<link name="l3"><collision><geometry><mesh filename="package://testpkg/meshes/box.stl"'
        ' scale="1 1 1"/></geometry></collision></link>'
        f'<link name="l4">{inertial(2.0, 0.02, 0.03, 0.04, xyz="0.1 0 0")}</link>'
        '<link name="tool0"/>'
    )
    joints = (joint("j1", "base", "l1") + joint("j2", "l1", "l2", axis="1 0 0")
              + joint("j3", "l2", "l3") + joint("j4", "l3", "l4", axis="0 0 1")
              + '<joint name="t" type="fixed"><parent link="l4"/><child link="tool0"/></joint>')
    return write(tmp_path, urdf(links, joints))


def test_estimate_from_box_cylinder_and_stl_mesh(tmp_path):
    path = geometry_urdf(tmp_path)
    with pytest.raises(ValueError, match=r"moving bodies without mass.*joint 'j1' moves "
                                         r"link\(s\) 'l1'.*estimate_inertia"):
        Robot.from_urdf(path)
    total = 30.0
    robot = Robot.from_urdf(path, estimate_inertia={"total_mass": total},
                            package_dirs=[tmp_path / "pkgs"])
    v_box, v_cyl, v_mesh = np.prod(BOX), math.pi * CYL_R**2 * CYL_L, np.prod(MESH_BOX)
    density = (total - 2.0) / (v_box + v_cyl + v_mesh)
    m = robot.masses
    assert m.sum() == pytest.approx(total, rel=1e-12)  # total mass honoured
    np.testing.assert_allclose(m, density * np.array([v_box, v_cyl, v_mesh, 0]) + [0, 0, 0, 2],
                               rtol=1e-12)
    R = rotation_rpy(BOX_RPY)
    want = [
        (BOX_AT, R @ box_inertia(*BOX, m[0]) @ R.T),
        (CYL_AT, rotation_rpy(CYL_RPY) @ np.diag([
            m[1] * (3 * CYL_R**2 + CYL_L**2) / 12] * 2 + [m[1] * CYL_R**2 / 2])
         @ rotation_rpy(CYL_RPY).T),
        (MESH_AT, box_inertia(*MESH_BOX, m[2])),
    ]
    for k, (com, inertia) in enumerate(want):
        link = robot.link(k)
        np.testing.assert_allclose(link["com"], com, rtol=0, atol=1e-12)
        assert np.max(np.abs(link["inertia"] - inertia)) <= 1e-9 * np.max(np.abs(inertia)), k
        assert robot.inertia_source[k].startswith("estimated")
    assert robot.inertia_source[3] == "urdf"
    # By density instead, and the missing-mesh error that names package_dirs.
    dense = Robot.from_urdf(path, estimate_inertia={"density": 1000.0},
                            package_dirs=[tmp_path / "pkgs"])
    assert dense.masses[0] == pytest.approx(1000.0 * v_box, rel=1e-12)
    with pytest.raises(ValueError, match="link 'l3'.*package://testpkg.*package_dirs"):
        Robot.from_urdf(path, estimate_inertia={"density": 1000.0})
    with pytest.raises(ValueError, match="total_mass 1.0 kg is not more than the 2.0 kg"):
        Robot.from_urdf(path, estimate_inertia={"total_mass": 1.0},
                        package_dirs=[tmp_path / "pkgs"])
    with pytest.raises(ValueError, match="estimate_inertia must be"):
        Robot.from_urdf(path, estimate_inertia={"mass": 3.0})


# ---------------------------------------------------------------------- repair
def sigma(inertia: np.ndarray) -> np.ndarray:
    return 0.5 * np.trace(inertia) * np.eye(3) - inertia


def test_nearest_consistent_inertia_against_brute_force():
    rng = np.random.default_rng(4)
    bad_cases = [np.diag([1.0, 1.0, 2.5]), np.diag([-0.1, 1.0, 1.0]),
                 np.diag([0.2, 0.3, 1.5])]
    for _ in range(5):
        R = Rotation.random(random_state=rng).as_matrix()
        bad_cases.append(R @ np.diag(rng.uniform(0.0, 1.0, 2).tolist() + [2.0]) @ R.T)
    for bad in bad_cases:
        assert check_link_inertia(1.0, bad) is not None
        fixed, distance = nearest_consistent(bad)
        assert check_link_inertia(1.0, fixed) is None
        assert distance == pytest.approx(np.linalg.norm(sigma(fixed) - sigma(bad)), abs=1e-14)

        target = sigma(bad)

        def objective(x: np.ndarray, target: np.ndarray = target) -> float:
            L = np.zeros((3, 3))  # Sigma = L L^T: every PSD second-moment matrix
            L[np.tril_indices(3)] = x
            return float(np.sum((L @ L.T - target) ** 2))

        best = min(minimize(objective, rng.normal(size=6), method="BFGS",
                            options={"gtol": 1e-13}).fun for _ in range(3))
        assert distance <= math.sqrt(best) + 1e-9, (distance, math.sqrt(best))


def test_repair_inertia_in_urdf(tmp_path):
    R = Rotation.from_rotvec([0.4, -0.3, 0.8]).as_matrix()
    bad = R @ np.diag([0.01, 0.01, 0.03]) @ R.T  # 0.01 + 0.01 < 0.03
    # exactly symmetric, as the URDF's six values make it: R D R^T through BLAS is not
    # always (it is not on AMD Zen), and the repair's distance is compared exactly below
    bad = np.triu(bad) + np.triu(bad, 1).T
    v = {k: repr(float(x)) for k, x in zip(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"),
                                           bad[np.triu_indices(3)], strict=True)}
    link2 = ('<link name="l2"><inertial><origin xyz="0.1 0.2 0"/><mass value="3"/><inertia '
             + " ".join(f'{k}="{x}"' for k, x in v.items()) + "/></inertial></link>")
    text = urdf(f'<link name="l1">{inertial()}</link>{link2}',
                joint("j1", "base", "l1") + joint("j2", "l1", "l2"))
    path = write(tmp_path, text)
    with pytest.raises(ValueError, match=r"link 'l2' <inertial>: <inertia> violates the "
                                         r"triangle inequality.*repair_inertia=True"):
        Robot.from_urdf(path)
    with pytest.warns(UserWarning, match="link 'l2': <inertia> violates the triangle "
                                         "inequality.*replaced by the nearest consistent"):
        robot = Robot.from_urdf(path, repair_inertia=True)
    fixed, distance = nearest_consistent(bad)
    link = robot.link(1)
    assert link["mass"] == 3.0 and np.array_equal(link["com"], [0.1, 0.2, 0.0])
    np.testing.assert_allclose(link["inertia"], fixed, rtol=0, atol=1e-15)
    assert robot.inertia_source == ["urdf", "repaired"]
    rep = robot.inertia_repairs["l2"]
    assert rep["distance"] == distance and np.allclose(rep["before"], bad)
    assert any("link 'l2'" in w and "nearest consistent" in w for w in robot.loaded["warnings"])
    # Recorded in the model: a round trip keeps it.
    back = Robot.from_urdf(robot.to_urdf(tmp_path / "back.urdf"))
    assert back.inertia_repairs == robot.inertia_repairs
    assert back.inertia_source == robot.inertia_source


# ---------------------------------------------------------------------- errors
def fails(tmp_path: Path, text: str, pattern: str, **kwargs) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ValueError, match=pattern) as info:
        Robot.from_urdf(path, **kwargs)
    assert str(path) in str(info.value)


TWO_FINGERS = urdf(
    f'<link name="palm">{inertial()}</link><link name="f1">{inertial()}</link>'
    f'<link name="f2">{inertial()}</link><link name="f1_tip"/>',
    joint("wrist", "base", "palm") + joint("finger1", "palm", "f1", jtype="prismatic")
    + joint("finger2", "palm", "f2", jtype="prismatic",
            extra='<mimic joint="finger1" multiplier="-1" offset="0.1"/>')
    + '<joint name="tipj" type="fixed"><parent link="f1"/><child link="f1_tip"/></joint>')


def test_two_candidate_tips_and_the_locks_that_follow(tmp_path):
    fails(tmp_path, TWO_FINGERS, r"branch at link 'palm' \(into 'finger1', 'finger2'\): "
                                 r"pass tip= one of: f1_tip, f2")
    path = write(tmp_path, TWO_FINGERS)
    robot = Robot.from_urdf(path, tip="palm", lock={"finger1": 0.3})
    assert robot.joint_names == ["wrist"]
    assert robot.locked == {"finger1": 0.3, "finger2": -0.3 + 0.1}  # mimic: -1 * 0.3 + 0.1
    # Default: 0 clipped into range; the mimic follows its leader.
    assert Robot.from_urdf(path, tip="palm").locked == {"finger1": 0.0, "finger2": 0.1}
    # The mimic on the chain, and a mimic off the chain whose leader is on it.
    fails(tmp_path, TWO_FINGERS, r"joint 'finger2' on the chain .* mimics joint 'finger1'.*"
                                 r"lock=\{'finger2': value\}", tip="f2")
    fails(tmp_path, TWO_FINGERS, r"joint 'finger2' is off the chain \(locked\) but mimics "
                                 r"joint 'finger1', which moves on it", tip="f1_tip")
    ok = Robot.from_urdf(path, tip="f1_tip", lock={"finger2": 0.0})
    assert ok.joint_names == ["wrist", "finger1"]


def test_lock_errors(tmp_path):
    fails(tmp_path, TWO_FINGERS, r"lock: 'fingre1' is not a joint of this file; its moving "
                                 r"joints are: wrist, finger1, finger2",
          tip="palm", lock={"fingre1": 0.0})
    fails(tmp_path, TWO_FINGERS, r"lock: joint 'finger1': value 2.5 is outside its range "
                                 r"\[-2.0, 2.0\]", tip="palm", lock={"finger1": 2.5})
    fails(tmp_path, TWO_FINGERS, r"lock: joint 'tipj' is fixed already", tip="palm",
          lock={"tipj": 0.0})


def test_kinematics_only_and_negative_inertia(tmp_path):
    text = urdf('<link name="a"><visual><geometry><box size="1 1 1"/></geometry></visual>'
                '</link><link name="b"/>', joint("j1", "base", "a") + joint("j2", "a", "b"))
    fails(tmp_path, text, r"kinematics-only description\): joint 'j1' moves link\(s\) 'a'; "
                          r"joint 'j2' moves link\(s\) 'b'.*estimate_inertia=\{'total_mass'")
    text = urdf(f'<link name="a">{inertial(1.0, ixx=-0.01)}</link>', joint("j1", "base", "a"))
    fails(tmp_path, text, r"link 'a' <inertial>: <inertia> ixx = -0.01 is negative")


# ---------------------------------------------------------------------- point payload
def test_point_payload_matches_pinocchio(tmp_path):
    base = Robot.irb6620()
    com = np.array([0.05, -0.02, 0.15])
    robot = base.with_payload(10.0, com)  # zero inertia about its CoM: a point mass
    model = pin.buildModelFromUrdf(str(base.to_urdf(tmp_path / "irb.urdf")))
    R_tip, p_tip = base.tip_frame
    n = base.dof
    model.inertias[n] = model.inertias[n] + pin.Inertia(10.0, p_tip + R_tip @ com,
                                                        np.zeros((3, 3)))
    data = model.createData()
    rng = np.random.default_rng(2)
    for _ in range(50):
        q, qd, qdd = rng.uniform(-2, 2, n), rng.normal(size=n), rng.normal(size=n)
        tau = pin.rnea(model, data, q, qd, qdd)
        assert np.max(np.abs(robot.inverse_dynamics(q, qd, qdd) - tau)) <= 1e-9 * np.max(
            np.abs(tau))
        qdd_pin = pin.aba(model, data, q, qd, tau)
        assert np.max(np.abs(robot.forward_dynamics(q, qd, tau) - qdd_pin)) <= 1e-9 * np.max(
            np.abs(qdd_pin))


def test_point_payload_scenario_runs():
    """`[plant] payload_mass = 50` (a point payload) through the FMU plant."""
    from cosim.runner import run_scenario

    sc = load("joint_ctc_x1").with_changes(plant={"payload_mass": 50.0},
                                           master={"duration": 0.02})
    _, rec = run_scenario(sc, progress=False)
    assert np.isfinite(rec["rms_error_rad"])


# ---------------------------------------------------------------------- singular models
def two_link(mass2: float, com2, inertia2) -> Robot:
    return Robot(name="s", link_names=["a", "b"], joint_names=["j1", "j2"],
                 joint_types=["revolute", "revolute"], joint_origin=[[0, 0, 0], [0.5, 0, 0]],
                 joint_rotation=[np.eye(3)] * 2, axis=[[0, 0, 1], [0, 0, 1]],
                 mass=[2.0, mass2], com=[[0.2, 0, 0], com2],
                 inertia=[np.eye(3) * 0.1, inertia2])


def test_singular_mass_matrix_is_an_error_naming_the_link():
    q, qd, tau = np.array([0.3, 0.4]), np.array([0.1, -0.2]), np.array([1.0, 2.0])
    for robot in (two_link(1.0, [0, 0, 0.3], np.zeros((3, 3))),  # point mass on its axis
                  two_link(0.0, [0, 0, 0], np.zeros((3, 3)))):    # massless last link
        with pytest.raises(ValueError, match=r"forward_dynamics: the mass matrix is singular "
                                             r"at this q: link 'b'"):
            robot.forward_dynamics(q, qd, tau)
        with pytest.raises(ValueError, match=r"mass_solve: the mass matrix is singular.*'b'"):
            robot.mass_solve(q, tau)
        # Armature makes the same model regular again: a finite answer.
        assert np.all(np.isfinite(robot._replace(armature=0.01).forward_dynamics(q, qd, tau)))
    # The same point mass off the axis is regular, and its answer is finite.
    regular = two_link(1.0, [0.1, 0, 0.3], np.zeros((3, 3)))
    assert np.all(np.isfinite(regular.forward_dynamics(q, qd, tau)))


def test_mimic_of_an_undefined_joint_matters_only_when_used(tmp_path):
    text = TWO_FINGERS.replace('<mimic joint="finger1"', '<mimic joint="nowhere"')
    fails(tmp_path, text, r"joint 'finger2': mimics joint 'nowhere', which is not defined; "
                          r"lock it", tip="palm")
    path = write(tmp_path, text)
    assert Robot.from_urdf(path, tip="palm", lock={"finger2": 0.5}).locked["finger2"] == 0.5
