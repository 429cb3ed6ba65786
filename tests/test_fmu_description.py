"""modelDescription.xml and the archive as other tools read them (issue 11 item 5)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

import fmu
from fmu.description import read_fingerprint
from fmu.runner import Session
from plant import Robot

_spec = importlib.util.spec_from_file_location(
    "robot_corpus", Path(__file__).parent / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)


@pytest.fixture(scope="module")
def urdf_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An FMU `fmu build` writes for a URDF robot with a prismatic joint."""
    robot = Robot(name="gantry/arm", link_names=["slider", "arm"], joint_names=["x", "a"],
                  joint_types=["prismatic", "revolute"], joint_origin=[[0, 0, 0], [0, 0, 0.2]],
                  joint_rotation=[np.eye(3), np.eye(3)], axis=[[1, 0, 0], [0, 1, 0]],
                  mass=[3.0, 1.0], com=[[0, 0, 0.1], [0, 0, -0.3]],
                  inertia=[np.eye(3) * 0.02, np.eye(3) * 0.01],
                  position_limits=[[-1, 1], [-2, 2]])
    return fmu.build(robot, tmp_path_factory.mktemp("u") / "gantry.fmu")


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """FMUs this source tree's descriptions make (linux64): the IRB 6620 and a URDF robot
    of the corpus (the UR5), FMI 2.0 and 3.0."""
    folder = tmp_path_factory.mktemp("built")
    robots = {"irb6620": Robot.irb6620(), "ur5": corpus.load("ur5")}
    return {f"{name}-{fmi}": fmu.build(robot, folder / f"{name}_{fmi}.fmu", fmi=fmi,
                                       platforms=["linux64"], sources=False)
            for name, robot in robots.items() for fmi in (2, 3)}


@pytest.mark.parametrize("which", ["default", "urdf", "irb6620-2", "irb6620-3", "ur5-2",
                                   "ur5-3"])
def test_two_checkers_find_no_problem(which: str, urdf_fmu: Path,
                                      built: dict[str, Path]) -> None:
    """fmpy.validate_fmu and fmu-manipulation-toolbox (XSD schema + semantic rules); the
    FMU runs to its end through fmpy."""
    path = {"default": fmu.default_fmu(), "urdf": urdf_fmu}.get(which) or built[which]
    assert validate_fmu(str(path)) == []
    proc = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox", "-input",
                           str(path), "-check"], capture_output=True, text=True)
    out = proc.stdout + proc.stderr
    version = "3" if which.endswith("-3") else "2"
    assert proc.returncode == 0, out
    assert f"compliant with FMI-{version}.0" in out and "No semantic error" in out
    if which in built:
        res = simulate_fmu(str(path), stop_time=0.2, output_interval=0.01)
        assert res["time"][-1] == pytest.approx(0.2)


@pytest.mark.parametrize("which", ["irb6620-2", "irb6620-3", "ur5-2", "ur5-3"])
def test_an_empty_joint_range_is_refused_at_initialisation(which: str,
                                                           built: dict[str, Path]) -> None:
    """q_min > q_max: exiting initialisation fails with a message naming the joint and
    both values (fmu/cpp/model.cpp, Robot::check_ranges)."""
    path = built[which]
    n = read_fingerprint(path)["dof"]
    if which.endswith("-2"):
        start = {"q_min[2]": 2.0, "q_max[2]": -1.0}
    else:
        start = {"q_min": [-3.0, 2.0] + [-3.0] * (n - 2), "q_max": [3.0, -1.0] + [3.0] * (n - 2)}
    messages: list[str] = []

    def logger(*args: object) -> None:
        text = args[-1]
        messages.append(text.decode() if isinstance(text, bytes) else str(text))

    with pytest.raises(Exception, match="ExitInitializationMode"):
        simulate_fmu(str(path), stop_time=0.1, start_values=start, logger=logger)
    assert any("joint 2: q_min[2] = 2 is above q_max[2] = -1" in m for m in messages), messages
    # Equal ends are a range of one point (plant.Robot allows it): accepted.
    same = ({"q_min[2]": 0.0, "q_max[2]": 0.0} if which.endswith("-2") else
            {"q_min": [-3.0, 0.0] + [-3.0] * (n - 2), "q_max": [3.0, 0.0] + [3.0] * (n - 2)})
    simulate_fmu(str(path), stop_time=0.01, start_values=same, logger=logger)


def test_an_empty_joint_range_is_refused_when_the_description_is_written() -> None:
    spec = fmu.spec_from_robot(Robot.irb6620())
    spec["position_limits"][2] = [1.0, -1.0]
    with pytest.raises(ValueError, match=r"joint 3 \('joint_3'\): q_min = 1.0 is above "
                                         r"q_max = -1.0"):
        fmu.description.parameter_starts(spec)


def test_attributes_units_and_names(urdf_fmu: Path) -> None:
    md = read_model_description(str(urdf_fmu))
    assert md.modelName == "gantry-arm"
    assert float(md.defaultExperiment.tolerance) == 1e-8
    assert md.version == fmu.description.package_version() and md.author
    assert md.copyright and "MPL-2.0" in md.license
    assert md.generationTool.startswith("soacosim ") and md.generationDateAndTime
    units = {u.name: u for u in md.unitDefinitions}
    assert [(d.name, d.factor) for d in units["rad"].displayUnits] == [("deg", 180 / np.pi)]
    by = {v.name: v for v in md.modelVariables}
    assert [by[f"moment_tip[{j}]"].unit for j in (1, 2, 3)] == ["N.m"] * 3
    assert [by[f"force_tip[{j}]"].unit for j in (1, 2, 3)] == ["N"] * 3
    assert [by[f"omega_tip[{j}]"].unit for j in (1, 2, 3)] == ["rad/s"] * 3
    assert [by[f"velocity_tip[{j}]"].unit for j in (1, 2, 3)] == ["m/s"] * 3
    # Old names are aliases (same value reference), readable by any importer.
    assert by["f_tip[4]"].valueReference == by["force_tip[1]"].valueReference
    assert by["f_tip[4]"].causality == "local" and by["v_tip[1]"].causality == "local"
    # Units, quantities, display units per joint type; limits with units and min.
    assert (by["q[1]"].unit, by["q[2]"].unit) == ("m", "rad")
    assert (by["q[2]"].displayUnit, by["q[2]"].quantity) == ("deg", "Angle")
    assert by["qd_max[2]"].unit == "rad/s" and by["tau_max[1]"].unit == "N"
    assert by["q_max[1]"].start == "1.0" and by["qd_max[1]"].start == "INF"
    assert by["link[1].Ixx"].min == "0.0" and by["h_internal"].min == "1e-09"
    assert by["range_policy"].type == "Integer" and by["range_policy"].max == "3"
    for v in md.modelVariables:
        if v.type == "Real":
            assert v.unit in units or v.unit is None and v.name == "dof", v.name


def test_archive_files_icon_and_documentation(urdf_fmu: Path) -> None:
    with zipfile.ZipFile(urdf_fmu) as z:
        modes = {i.filename: (i.external_attr >> 16) & 0o777 for i in z.infolist()}
        png = z.read("model.png")
        doc = z.read("documentation/index.html").decode()
    assert set(modes.values()) == {0o644}
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 1000
    for name in ("link[2].mass", "q_min[1]", "range_policy", "moment_tip[3]"):
        assert f"<code>{name}</code>" in doc
    assert "M(q) qdd" in doc and "Data provenance" in doc and "MPL-2.0" in doc
    assert "src=\"http" not in doc and "href=" not in doc  # self-contained
    shipped = zipfile.ZipFile(fmu.default_fmu()).read("documentation/index.html").decode()
    assert "Table 6.2" in shipped  # the IRB 6620's data provenance


def test_log_categories_declared_and_undeclared_refused() -> None:
    md = read_model_description(str(fmu.default_fmu()))
    declared = [c.name for c in md.logCategories]
    assert declared == [c for c, _d in fmu.description.LOG_CATEGORIES]
    with Session(fmu.default_fmu()) as s:
        s.fmu.setDebugLogging(True, declared)  # every declared one is accepted
        with pytest.raises(FMICallException):
            s.fmu.setDebugLogging(True, ["logEvents"])
        assert any("unknown log category 'logEvents'" in m for _s, _c, m in s.messages)


def test_initial_unknowns_have_exact_dependencies() -> None:
    """Perturbing each known at initialization (parameters with start, inputs) changes
    exactly the initial unknowns whose dependencies list it."""
    md = read_model_description(str(fmu.default_fmu()))
    unknowns = [u.variable for u in md.initialUnknowns]
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.initialUnknowns}
    by = {v.name: v for v in md.modelVariables}
    knowns = [v for v in md.modelVariables if v.type == "Real" and (
        v.causality == "input" or v.causality == "parameter")
        # the massless payload's inertia must stay zero: not settable alone
        and not (v.name.startswith("payload.I"))]
    with Session(fmu.default_fmu()) as s:
        names = [u.name for u in unknowns]

        def initial(change: tuple[str, float] | None) -> np.ndarray:
            s.fmu.reset()
            s.fmu.setupExperiment(startTime=0.0)
            s.fmu.enterInitializationMode()
            s.set([f"q0[{k}]" for k in range(1, 7)] + [f"qd0[{k}]" for k in range(1, 7)],
                  [0.1, 0.3, -0.2, 0.4, 0.5, -0.3, 0.2, -0.1, 0.3, 0.4, -0.2, 0.5])  # generic
            s.set(["tau[1]", "tau[4]"], [50.0, -20.0])
            if change:
                s.set([change[0]], [change[1]])
            values = s.get(names)
            s.fmu.exitInitializationMode()
            return values

        base = initial(None)
        base_point = dict(zip([f"q0[{k}]" for k in range(1, 7)] +
                              [f"qd0[{k}]" for k in range(1, 7)] + ["tau[1]", "tau[4]"],
                              [0.1, 0.3, -0.2, 0.4, 0.5, -0.3, 0.2, -0.1, 0.3, 0.4, -0.2,
                               0.5, 50.0, -20.0], strict=True))
        pairs_listed = pairs_changed = 0
        for v in knowns:
            start = float(v.start) if v.start is not None else 0.0
            if not np.isfinite(start):
                start = 1e3
            # Small changes keep every inertia physical (triangle inequality).
            if v.name.startswith(("q0", "qd0", "tau[")):
                start = float(base_point.get(v.name, 0.0))
            value = start + 0.01 if v.name.startswith(("q0", "qd0")) else (
                start * 1.01 + 1e-3)
            if v.name.endswith(("Ixx", "Iyy", "Izz")):  # the largest moment shrinks
                body = v.name.rsplit(".", 1)[0]
                diag = [float(by[f"{body}.{c}"].start) for c in ("Ixx", "Iyy", "Izz")]
                value = start * (0.99 if start == max(diag) else 1.01)
            changed = {n for n, a, b in zip(names, base, initial((v.name, value)),
                                            strict=True) if a != b}
            listed = {n for n in names if v.name in deps[n]}
            assert changed <= listed, (v.name, changed - listed)  # none missing
            pairs_listed += len(listed)
            pairs_changed += len(changed)
    # Dependencies are structural: a few are zero at this point (the CoM of link 1 along
    # its vertical axis for qdd, q0[1] for the flange height), the rest change.
    assert pairs_changed >= 0.9 * pairs_listed
