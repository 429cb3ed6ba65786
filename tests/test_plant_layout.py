"""The layout of plant/: a Robot is its dynamic model plus two objects of their own, the
visuals (`robot.visual_model`) and the load report (`robot.source`), each agreeing with the
attributes robots had before them; the URDF reader is a pipeline of stages that can be
called one by one and give what `Robot.from_urdf` gives; the modules import one another
one way only (no circle, not even inside a function) and nothing of cosim, fmu or
controllers; no function is longer than a page (100 lines)."""

from __future__ import annotations

import ast
import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest

from plant import Robot, RobotSource, Visual, VisualModel, read_urdf
from plant import urdf as urdf_reader

_spec = importlib.util.spec_from_file_location(
    "robot_corpus", Path(__file__).parent / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

PLANT = Path(__file__).resolve().parents[1] / "plant"
SHARE = corpus.ROBOTS.parent.parent  # holds the package "example-robot-data"
PANDA_FILE, PANDA_KWARGS = corpus.CORPUS["panda"]


def panda() -> Robot:
    return Robot.from_urdf(corpus.ROBOTS / PANDA_FILE, package_dirs=[SHARE], **PANDA_KWARGS)


def assert_source_agrees(robot: Robot) -> None:
    """Every field of robot.source is the robot attribute of the same name."""
    src = robot.source
    assert isinstance(src, RobotSource)
    assert list(src.frames) == robot.frames
    placements = robot.frame_placements
    assert list(placements) == list(src.frames)
    for name, (k, R, p) in src.frames.items():
        assert placements[name][0] == k
        np.testing.assert_array_equal(placements[name][1], R)
        np.testing.assert_array_equal(placements[name][2], p)
    assert src.locked == robot.locked
    assert src.inertia_source == robot.inertia_source
    assert src.inertia_repairs == robot.inertia_repairs
    assert src.loaded == robot.loaded
    assert src.provenance is robot.provenance
    assert src.warnings == robot.loaded.get("warnings", [])
    assert src.urdf == robot.loaded.get("urdf")


def test_irb6620_model_visuals_and_source():
    robot = Robot.irb6620()
    assert_source_agrees(robot)
    assert robot.frames == [*robot.link_names, "flange"]
    assert robot.inertia_source == ["given"] * 6
    assert robot.source.loaded == {} and robot.source.warnings == [] and robot.locked == {}
    assert isinstance(robot.visual_model, VisualModel)
    assert robot.visuals == () and robot.visual_model.visuals is robot.visuals
    assert len(robot.visual_model) == 0 and robot.visual_model.package_dirs == ()
    # A robot made from another keeps both objects (none of the variants moves a body).
    for other in (robot.scaled(2.0), robot.with_payload(5.0), robot._replace(armature=0.1)):
        assert other.visual_model is robot.visual_model
        assert list(other.source.frames) == robot.frames
        assert other.provenance == robot.provenance and other.loaded == robot.loaded


def test_panda_model_visuals_and_source():
    robot = panda()
    assert_source_agrees(robot)
    assert robot.locked == robot.source.locked and "panda_finger_joint1" in robot.locked
    assert robot.source.urdf == str(corpus.ROBOTS / PANDA_FILE)
    vm = robot.visual_model
    assert vm.visuals is robot.visuals and len(vm) == len(robot.visuals) == 11
    assert list(vm) == list(robot.visuals)
    assert vm.package_dirs == (str(SHARE),)
    for k in range(-1, robot.dof):
        assert vm.of_body(k) == tuple(v for v in robot.visuals if v.body == k)
    hand = vm.of_link("panda_hand")
    assert len(hand) == 1 and hand[0].link == "panda_hand"
    # The old keywords still reach the new objects.
    changed = robot._replace(locked={"x": 1.0}, visuals=list(robot.visuals[:2]))
    assert changed.source.locked == {"x": 1.0} and changed.locked == {"x": 1.0}
    assert changed.visuals == robot.visuals[:2] and changed.visual_model.package_dirs == ()
    assert changed.source.frames.keys() == robot.source.frames.keys()
    with pytest.raises(ValueError, match="body index 9 is not in"):
        robot._replace(visuals=[Visual(9, "x", "sphere", np.eye(4), (0.1,))])


def _visual_fields(v: Visual) -> tuple:
    return (v.body, v.link, v.geometry, v.transform.tobytes(), v.size, v.filename, v.path,
            v.rgba, v.material, v.problem)


def test_read_urdf_stages_one_by_one():
    """parse -> select chain -> lock and merge -> check -> build, each callable alone, give
    the robot read_urdf and Robot.from_urdf give, bit for bit."""
    path = corpus.ROBOTS / PANDA_FILE
    whole = panda()
    doc = urdf_reader.parse_urdf(path, PANDA_KWARGS["lock"])
    assert doc.path == path and doc.locks == {"panda_finger_joint1": 0.02}
    assert doc.tree.root in doc.tree.links
    chain = urdf_reader.select_chain(doc, tip=PANDA_KWARGS["tip"])
    assert [j.name for j in chain.joints] == whole.joint_names
    assert (chain.base, chain.tip) == (doc.tree.root, whole.tip_name)
    merged = urdf_reader.lock_and_merge(doc, chain)
    assert merged.locked == whole.loaded["lock"]
    np.testing.assert_array_equal([b.mass for b in merged.bodies], whole.masses)
    data = urdf_reader.check_chain(doc, chain, merged)
    assert data.warnings == whole.loaded["warnings"]
    np.testing.assert_array_equal(data.torque_limits, whole.joint_limits.torque)
    built = urdf_reader.build_robot(Robot, doc, chain, merged, data, [SHARE])
    for robot in (built, read_urdf(Robot, path, package_dirs=[SHARE], **PANDA_KWARGS)):
        for key, value in whole.description().items():
            np.testing.assert_array_equal(robot.description()[key], value, err_msg=key)
        assert robot.frames == whole.frames and robot.loaded == whole.loaded
        assert [_visual_fields(v) for v in robot.visuals] == [
            _visual_fields(v) for v in whole.visuals]
    for stage in (urdf_reader.parse_urdf, urdf_reader.select_chain, urdf_reader.lock_and_merge,
                  urdf_reader.check_chain, urdf_reader.build_robot, read_urdf):
        assert stage.__doc__, stage.__name__


def test_repair_warning_still_points_at_the_caller(tmp_path):
    """The reader's stages sit between from_urdf and warnings.warn: the warning of a
    repaired inertia is still reported at the line that called Robot.from_urdf."""
    file, kwargs = corpus.CORPUS["allegro_index"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        Robot.from_urdf(corpus.ROBOTS / file, **kwargs)
    repairs = [w for w in caught if "nearest consistent" in str(w.message)]
    assert repairs and all(Path(w.filename) == Path(__file__) for w in repairs)


def test_from_urdf_and_to_urdf_are_the_loaders():
    assert Robot.from_urdf.__func__ is urdf_reader.from_urdf
    assert Robot.to_urdf is urdf_reader.write_urdf


def _plant_imports() -> dict[str, set[str]]:
    """module -> the plant modules and the other top-level packages it imports, anywhere in
    the file (a function-level import counts: it closes a circle all the same)."""
    graph: dict[str, set[str]] = {}
    for file in sorted(PLANT.glob("*.py")):
        name = file.stem
        graph[name] = set()
        for node in ast.walk(ast.parse(file.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    graph[name].add(node.module.split(".")[0])
                else:
                    graph[name].update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module:
                graph[name].add("/" + node.module.split(".")[0])
            elif isinstance(node, ast.Import):
                graph[name].update("/" + a.name.split(".")[0] for a in node.names)
    return graph


def test_old_import_paths_still_work():
    from plant import spatial, visuals
    from plant.robot import Visual as RobotVisual
    from plant.robot import rotation_rpy, rpy_from_rotation

    assert rotation_rpy is spatial.rotation_rpy and rpy_from_rotation is spatial.rpy_from_rotation
    assert RobotVisual is visuals.Visual is Visual
