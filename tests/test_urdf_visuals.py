"""URDF `<visual>` elements on the loaded Robot (issue 15): placed through fixed and locked
joints exactly where Pinocchio's visual model puts them (`buildGeomFromUrdf(..., VISUAL)` of
the same file, reduced at our locks: the independent oracle), primitives, materials and mesh
names resolved as documented (package:// above the URDF, ROS_PACKAGE_PATH, relative), and a
missing or unreadable mesh: one warning naming file and link, that body drawn as lines, never
a crash. The browser side is tests/test_browser_meshes.py."""

from __future__ import annotations

import base64
import importlib.util
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh
from scipy.spatial import cKDTree

from cosim.cli import main
from cosim.report.animate import MESH_FACE_BUDGET, _mesh_parts, visual_data
from plant import Robot, Visual

_spec = importlib.util.spec_from_file_location(
    "robot_corpus", Path(__file__).parent / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

# The folder holding the package "example-robot-data" that the URDFs' package:// names.
SHARE = corpus.ROBOTS.parent.parent
# Chains with fixed joints, locked joints (fingers, the rest of a humanoid or a mobile base),
# base links, primitives and meshes; Pinocchio reads every one of them in ~1 s.
ROBOTS = ["ur5", "panda", "kinova_j2s6s200", "talos_left_arm", "tiago_arm", "pr2_right_arm",
          "icub_right_arm", "talos_full_left_arm"]


def _pin_visual_model(robot: Robot, urdf: Path) -> tuple[pin.Model, pin.GeometryModel]:
    """Pinocchio's model and visual model of the same file, the joints off our chain locked
    at our values (buildReducedModel moves their geometry onto the joints that stay)."""
    full = pin.buildModelFromUrdf(str(urdf))
    geom = pin.buildGeomFromUrdf(full, str(urdf), pin.GeometryType.VISUAL,
                                 package_dirs=[str(SHARE)])
    q_ref = pin.neutral(full)
    lock_ids = []
    for jid in range(1, full.njoints):
        name = full.names[jid]
        if name in robot.joint_names:
            continue
        j, v = full.joints[jid], robot.locked[name]
        if j.nq == 2:  # continuous: (cos, sin)
            q_ref[j.idx_q:j.idx_q + 2] = [np.cos(v), np.sin(v)]
        else:
            q_ref[j.idx_q] = v
        lock_ids.append(jid)
    if not lock_ids:
        return full, geom
    return pin.buildReducedModel(full, geom, lock_ids, q_ref)


def _pin_q(model: pin.Model, q: np.ndarray) -> np.ndarray:
    out = []
    for k in range(1, model.njoints):
        out += ([np.cos(q[k - 1]), np.sin(q[k - 1])] if model.joints[k].nq == 2
                else [q[k - 1]])
    return np.array(out)


def _names(robot: Robot) -> list[str]:
    """Pinocchio's geometry names, LINK_i (the i-th <visual> of LINK), for ours."""
    count: dict[str, int] = {}
    out = []
    for v in robot.visuals:
        out.append(f"{v.link}_{count.get(v.link, 0)}")
        count[v.link] = count.get(v.link, 0) + 1
    return out


@pytest.mark.parametrize("name", ROBOTS)
def test_visuals_sit_where_pinocchio_puts_them(name):
    robot = corpus.load(name)
    urdf = corpus.ROBOTS / corpus.CORPUS[name][0]
    model, gmodel = _pin_visual_model(robot, urdf)
    assert list(model.names)[1:] == robot.joint_names
    ours = dict(zip(_names(robot), robot.visuals, strict=True))
    theirs = {o.name: i for i, o in enumerate(gmodel.geometryObjects)}
    assert set(ours) == set(theirs)  # every visual of every link, none twice
    assert all(v.problem is None for v in robot.visuals)  # the wheel ships every mesh
    data, gdata = model.createData(), pin.GeometryData(gmodel)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(5):
        q = corpus.random_state(robot, rng)[0]
        pin.forwardKinematics(model, data, _pin_q(model, q))
        pin.updateGeometryPlacements(model, data, gmodel, gdata)
        for gname, v in ours.items():
            expect = gdata.oMg[theirs[gname]].homogeneous
            worst = max(worst, float(np.max(np.abs(robot.visual_pose(q, v) - expect))))
    assert worst <= 1e-9, worst
    colours = 0
    for gname, v in ours.items():
        o = gmodel.geometryObjects[theirs[gname]]
        g = o.geometry
        if v.geometry == "mesh":
            assert Path(v.path) == Path(o.meshPath).resolve(), gname
            assert np.array_equal(v.size, o.meshScale), gname
        elif v.geometry == "box":
            assert np.allclose(v.size, 2 * g.halfSide, rtol=1e-12), gname
        elif v.geometry == "cylinder":
            assert np.allclose(v.size, [g.radius, 2 * g.halfLength], rtol=1e-12), gname
        else:
            assert v.geometry == "sphere" and np.isclose(v.size[0], g.radius, rtol=1e-12)
        if v.rgba is not None:  # Pinocchio keeps the <material> colour in float32
            assert np.allclose(v.rgba, o.meshColor, atol=1e-7), gname
            colours += 1
    if name in ("tiago_arm", "pr2_right_arm", "talos_left_arm"):
        assert colours > 0  # these files give colours: the comparison ran


def test_visuals_follow_the_robot_through_its_variants():
    panda = corpus.load("panda")
    assert len(panda.visuals) == 11  # 8 links, the hand, 2 fingers (locked at 0.02 m)
    for other in (panda.scaled(1.5), panda.with_payload(1.0),
                  panda.with_masses(panda.masses * 2)):
        assert other.visuals == panda.visuals
    assert Robot.irb6620().visuals == ()
    with pytest.raises(ValueError, match=r"visual of link 'x': body index 7 is not in "
                                         r"\[-1, 6\]"):
        panda._replace(visuals=[Visual(7, "x", "sphere", np.eye(4), (0.1,))])


def _arm_urdf(folder: Path) -> Path:
    """A two-joint arm with every kind of visual: a box with a named material on the base,
    a cylinder with an inline colour and an <origin>, a link on a fixed joint with a
    sphere whose material another link defines, meshes by relative name, by package:// found
    through ROS_PACKAGE_PATH and one not found, and visuals that cannot be drawn."""
    (folder / "meshes").mkdir(parents=True)
    # a ROS package: urdf/ and meshes/ side by side, so "../meshes" stays inside it
    (folder / "package.xml").write_text("<package><name>arm</name></package>\n")
    trimesh.creation.box((0.1, 0.2, 0.3)).export(folder / "meshes" / "part.stl")
    pkg = folder / "elsewhere" / "mypkg" / "meshes"
    pkg.mkdir(parents=True)
    trimesh.creation.icosphere(1).export(pkg / "ball.stl")
    inertial = ('<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" '
                'iyz="0" izz="0.01"/></inertial>')
    urdf = folder / "urdf" / "arm.urdf"
    urdf.parent.mkdir()
    urdf.write_text(f"""<?xml version="1.0"?>
<robot name="arm">
  <material name="steel"><color rgba="0.5 0.5 0.6 1"/></material>
  <link name="base"><visual><geometry><box size="0.4 0.4 0.1"/></geometry>
    <material name="steel"/></visual></link>
  <link name="l1">{inertial}
    <visual><origin xyz="0 0 0.25" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="0.5"/></geometry>
      <material name="red"><color rgba="0.9 0.1 0.1 1"/></material></visual></link>
  <link name="l1_tip"><visual><origin xyz="0.01 0 0"/>
    <geometry><sphere radius="0.07"/></geometry><material name="red"/></visual></link>
  <link name="l2">{inertial}
    <visual><origin xyz="0.2 0 0" rpy="0.3 0 0"/>
      <geometry><mesh filename="../meshes/part.stl" scale="0.5 0.5 0.5"/></geometry></visual>
    <visual><geometry><mesh filename="package://mypkg/meshes/ball.stl" scale="0.1"/>
      </geometry></visual>
    <visual><geometry><mesh filename="package://nopkg/meshes/gone.stl"/></geometry></visual>
    <visual><geometry><capsule radius="0.1" length="0.2"/></geometry></visual>
    <visual><geometry><box size="0.1 0.1"/></geometry></visual>
    <visual><geometry><sphere radius="0.1"/></geometry>
      <material name="bad"><color rgba="1 0 0"/></material></visual></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="2"/></joint>
  <joint name="tipj" type="fixed"><parent link="l1"/><child link="l1_tip"/>
    <origin xyz="0 0 0.5" rpy="0 0 0.5"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.5"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="2"/></joint>
</robot>
""")
    return urdf


def _T(R: np.ndarray, p: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _rx(a: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _ry(a: float) -> np.ndarray:
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _rz(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_primitives_materials_and_mesh_names(tmp_path, monkeypatch):
    urdf = _arm_urdf(tmp_path)
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "elsewhere"))
    robot = Robot.from_urdf(urdf)  # visuals that cannot be drawn never fail the load
    v = robot.visuals
    assert [(x.body, x.link, x.geometry) for x in v] == [
        (-1, "base", "box"), (0, "l1", "cylinder"), (0, "l1_tip", "sphere"),
        (1, "l2", "mesh"), (1, "l2", "mesh"), (1, "l2", "mesh"), (1, "l2", "capsule"),
        (1, "l2", "box"), (1, "l2", "sphere")]
    # Closed forms: URDF rpy is Rz Ry Rx; the fixed joint's origin composes with the visual's.
    assert v[0].size == (0.4, 0.4, 0.1) and v[0].rgba == (0.5, 0.5, 0.6, 1.0)
    assert v[0].material == "steel" and np.array_equal(v[0].transform, np.eye(4))
    assert v[1].size == (0.05, 0.5) and v[1].rgba == (0.9, 0.1, 0.1, 1.0)
    assert np.allclose(v[1].transform, _T(_ry(np.pi / 2), [0, 0, 0.25]), atol=1e-15)
    assert v[2].size == (0.07,) and v[2].rgba == (0.9, 0.1, 0.1, 1.0)  # "red" by name
    assert np.allclose(v[2].transform, _T(_rz(0.5), [0, 0, 0.5]) @ _T(np.eye(3), [0.01, 0, 0]),
                       atol=1e-15)
    assert v[3].path == str((tmp_path / "meshes" / "part.stl").resolve())
    assert v[3].size == (0.5, 0.5, 0.5) and v[3].filename == "../meshes/part.stl"
    assert np.allclose(v[3].transform, _T(_rx(0.3), [0.2, 0, 0]), atol=1e-15)
    assert v[4].path == str(tmp_path / "elsewhere" / "mypkg" / "meshes" / "ball.stl")
    assert v[4].size == (0.1, 0.1, 0.1)  # one number: the same scale on every axis
    assert v[5].path is None and v[5].problem == (
        "mesh 'package://nopkg/meshes/gone.stl' not found (no folder 'nopkg' holding it "
        "above the URDF, in package_dirs or in ROS_PACKAGE_PATH)")
    assert v[6].problem == ("link 'l2' <visual>: geometry <capsule> is not one of mesh, box, "
                            "cylinder, sphere")
    assert v[7].problem == "link 'l2' <visual> box size: '0.1 0.1' is not a list of 3 numbers"
    assert v[8].problem == ("link 'l2' <visual> material color rgba: '1 0 0' is not a list "
                            "of 4 numbers")
    assert [x.drawable for x in v] == [True] * 5 + [False] * 4
    q = np.array([0.4, -0.7])
    fk = robot.forward_kinematics(q)
    assert np.allclose(robot.visual_pose(q, v[3]), fk[1] @ v[3].transform, atol=1e-15)
    # Without ROS_PACKAGE_PATH the package is not found, and the message says where it looked.
    monkeypatch.delenv("ROS_PACKAGE_PATH")
    assert Robot.from_urdf(urdf).visuals[4].problem.startswith(
        "mesh 'package://mypkg/meshes/ball.stl' not found")

    meshes, keys = [], {}
    visuals, lines, problems = visual_data(robot, meshes, keys)
    # The base and body 0 are drawn from their visuals; body 1 (missing mesh, a capsule,
    # ...) falls back to its line (segment 2: joint 2 -> flange).
    assert lines == [False, False, True]
    assert problems == [f"link 'l2': {x.problem}; that body is drawn as lines" for x in v[5:]]
    assert [x["kind"] for x in visuals] == ["box", "cylinder", "sphere", "mesh", "mesh"]
    part = visuals[3]
    assert part["rgba"] is None and len(part["parts"]) == 1
    got = np.frombuffer(base64.b64decode(meshes[part["parts"][0]]["p"]), "<f4").reshape(-1, 3)
    expect = trimesh.load(tmp_path / "meshes" / "part.stl").vertices * 0.5
    assert np.allclose(np.sort(got, axis=0), np.sort(expect, axis=0), atol=1e-7)  # 12 faces
    assert part["T"] == [*v[3].transform[:3, 3], *v[3].transform[:3, :3].ravel()]


def _decoded(mesh: dict) -> tuple[np.ndarray, np.ndarray]:
    pos = np.frombuffer(base64.b64decode(mesh["p"]), "<f4").reshape(-1, 3)
    idx = np.frombuffer(base64.b64decode(mesh["i"]), "<u4").reshape(-1, 3)
    return pos.astype(float), idx


def _parts(v: Visual) -> tuple:
    st = Path(v.path).stat()
    return _mesh_parts(v.path, (st.st_mtime_ns, st.st_size), v.size)


def _surface_distance(points: np.ndarray, triangles: np.ndarray, tol: float) -> np.ndarray:
    """Distance of each point to a triangle soup, exact where it matters: the nearest vertex
    bounds it from above; where that bound passes `tol`, the exact distance to every
    triangle whose bounding box is nearer than the bound (no other can be nearer)."""
    d, _ = cKDTree(triangles.reshape(-1, 3)).query(points)
    lo, hi = triangles.min(axis=1), triangles.max(axis=1)
    for k in np.flatnonzero(d > tol):
        gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo - points[k], points[k] - hi)), axis=1)
        near = np.flatnonzero(gap < d[k])
        cp = trimesh.triangles.closest_point(triangles[near],
                                             np.repeat(points[k][None], len(near), axis=0))
        d[k] = min(d[k], float(np.min(np.linalg.norm(cp - points[k], axis=1))))
    return d


def test_meshes_are_decimated_to_the_budget_and_keep_their_shape():
    panda = corpus.load("panda")
    meshes, keys = [], {}
    visuals, lines, problems = visual_data(panda, meshes, keys)
    assert problems == [] and lines == [False] * 8
    before = sum(len(f) for v in panda.visuals for _, f, _ in _parts(v))
    after = sum(m["faces"] for m in meshes)
    assert before == 134924 and 0.9 * MESH_FACE_BUDGET <= after <= MESH_FACE_BUDGET
    for v, vis in zip(visuals, panda.visuals, strict=True):
        triangles = np.vstack([p[f] for p, f, _ in _parts(vis)])
        for i in v["parts"]:
            pos, idx = _decoded(meshes[i])
            assert len(idx) == meshes[i]["faces"] and idx.max() < len(pos)
            # Within 2 mm of the vendor's surface: under a pixel of the page's view of a 1 m
            # arm (~500 px).
            worst = float(np.max(_surface_distance(pos, triangles, 2e-3)))
            assert worst <= 2e-3, (v["link"], worst)
    # A second run of the same robot on the page adds no mesh.
    again, _, _ = visual_data(panda, meshes, keys)
    assert again == visuals and sum(m["faces"] for m in meshes) == after
    # A tighter budget is kept too, though some surfaces stop short of their share.
    ur5, budget = corpus.load("ur5"), MESH_FACE_BUDGET // 3
    meshes = []
    visual_data(ur5, meshes, {}, budget)
    assert 0.8 * budget <= sum(m["faces"] for m in meshes) <= budget


def _ur5_copy(folder: Path) -> Path:
    """The UR5 of example-robot-data copied with its visual meshes (so they can go missing),
    under a folder named as the package its URDF names."""
    src = corpus.ROBOTS / "ur_description"
    dst = folder / "example-robot-data" / "robots" / "ur_description"
    shutil.copytree(src / "urdf", dst / "urdf")
    shutil.copytree(src / "meshes" / "ur5" / "visual", dst / "meshes" / "ur5" / "visual")
    return dst / "urdf" / "ur5_robot.urdf"


def _page_data(page: Path) -> dict:
    m = re.search(r'<script type="application/json" id="soacosim-data">(.*?)</script>',
                  page.read_text(), re.S)
    assert m is not None
    return json.loads(m.group(1))


def test_missing_mesh_warns_once_and_that_body_is_lines(tmp_path, capsys, monkeypatch):
    urdf = _ur5_copy(tmp_path / "robots")
    scenario = tmp_path / "sc" / "ur5.toml"
    scenario.parent.mkdir()
    rel = Path("..") / urdf.relative_to(tmp_path)  # relative to the scenario's folder
    scenario.write_text(f"""name = "ur5"
[plant]
urdf = "{rel.as_posix()}"
[trajectory]
type = "sines"
preset = "none"
amplitude = 0.3
frequency_hz = 0.5
offset = [0.0, -1.2, 1.2, -1.0, -1.5, 0.0]
[limits]
torque = false
[master]
duration = 0.2
""")
    run = tmp_path / "run"
    monkeypatch.chdir(scenario.parent)  # the scenario named relative to this folder
    assert main(["run", "ur5.toml", "--out", str(run), "--quiet"]) == 0
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["robot_urdf"]["path"] == str(urdf.resolve())
    ur5 = Robot.from_urdf(urdf)
    assert all(v.path.startswith(str(urdf.parents[1])) for v in ur5.visuals)  # the copy's
    meshes = urdf.parents[1] / "meshes" / "ur5" / "visual"
    (meshes / "forearm.dae").unlink()
    (meshes / "wrist1.dae").write_text("not a mesh")
    monkeypatch.chdir(tmp_path)  # elsewhere: the run's record finds the same URDF
    capsys.readouterr()
    assert main(["animate", str(run), str(run), "--out", "pair.html"]) == 0
    err = capsys.readouterr().err.splitlines()
    # One warning per visual that cannot be drawn (not one per run), naming file and link.
    assert len(err) == 2, err
    assert err[0].startswith("soacosim animate: warning: ") and "link 'forearm_link'" in err[0]
    assert "mesh 'package://example-robot-data/robots/ur_description/meshes/ur5/visual/" \
           "forearm.dae' not found" in err[0]
    assert f"mesh {meshes / 'wrist1.dae'} of link 'wrist_1_link': cannot read" in err[1]
    data = _page_data(tmp_path / "pair.html")
    for r in data["runs"]:  # forearm (body 2) and wrist 1 (body 3): lines; the rest meshes
        assert r["lines"] == [False, False, False, True, True, False, False]
        assert [v["link"] for v in r["visuals"]] == [
            "base_link", "shoulder_link", "upper_arm_link", "wrist_2_link", "wrist_3_link"]
    assert data["runs"][0]["visuals"] == data["runs"][1]["visuals"]  # one mesh table
    assert len(data["meshes"]) == len({i for v in data["runs"][0]["visuals"]
                                       for i in v["parts"]})

    # The URDF changed since the run: said, and the page shows the file as it is now.
    urdf.write_text(urdf.read_text() + "<!-- edited -->\n")
    assert main(["animate", str(run), "--out", "one.html"]) == 0
    err = capsys.readouterr().err
    assert f"the run's robot URDF {urdf.resolve()} has changed since the run" in err
    # Moved: a clear error, exit 2.
    urdf.rename(urdf.with_name("moved.urdf"))
    assert main(["animate", str(run), "--out", "one.html"]) == 2
    err = capsys.readouterr().err
    assert (f"the run's robot is the URDF {urdf.resolve()}, which is not there any more "
            "(moved or deleted since the run)") in err and err.count("\n") == 1
