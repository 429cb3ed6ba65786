"""The variable table, the generated C++ header and modelDescription.xml cannot drift."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

import fmu
from fmu import variables
from fmu.description import parameter_starts, spec_from_json
from fmu.runner import Session
from plant import Robot

ROOT = Path(__file__).resolve().parent.parent


def test_header_is_generated_from_the_table() -> None:
    text = (ROOT / "fmu" / "cpp" / "variables.inc").read_text()
    assert text == variables.header(), "run: python fmu/variables.py > fmu/cpp/variables.inc"


def test_json_reader_matches_robot_description() -> None:
    """The stdlib JSON reader (used at install time) builds what plant.Robot builds."""
    robot = Robot.irb6620()
    spec = spec_from_json(ROOT / "plant" / "data" / "irb6620.json")
    ref = fmu.spec_from_robot(robot)
    assert spec["joint_types"] == ref["joint_types"]
    assert spec["joint_names"] == ref["joint_names"] and spec["link_names"] == ref["link_names"]
    for key, value in ref["description"].items():
        if key == "dof":
            continue
        assert np.allclose(spec["description"][key], value, rtol=0, atol=1e-15), key
    assert np.array_equal(spec["position_limits"], ref["position_limits"])


def test_model_description_lists_the_table() -> None:
    robot = Robot.irb6620()
    md = read_model_description(str(fmu.default_fmu()))
    real = [v for v in md.modelVariables if v.name != "dof"]
    expected = variables.expand(robot.joint_types, robot.joint_names, robot.link_names)
    assert [(v.name, v.valueReference) for v in real] == [(e.name, e.vr) for e in expected]
    assert len({v.name for v in real}) == len(real)
    for v in real:
        assert (v.unit or v.type == "Integer") and v.description, v.name
    names = {v.name for v in real}
    for k in range(1, 7):
        assert {f"tau[{k}]", f"q[{k}]", f"qd[{k}]", f"qdd[{k}]", f"link[{k}].mass",
                f"link[{k}].com[3]", f"link[{k}].Iyz", f"joint[{k}].viscous",
                f"joint[{k}].coulomb", f"joint[{k}].armature", f"q0[{k}]", f"qd0[{k}]"} <= names
    assert {"f_tip[6]", "p_tip[3]", "quat_tip[4]", "v_tip[6]", "gravity[3]", "payload.mass",
            "payload.com[1]", "payload.Izz", "h_internal"} <= names
    assert "tau[7]" not in names
    # Start values are the robot's parameters.
    starts = parameter_starts(fmu.spec_from_robot(robot))
    for v in real:
        if v.causality == "parameter":
            e = next(e for e in expected if e.name == v.name)
            assert float(v.start) == starts[e.group.field][e.index], v.name
    # Direct feedthrough: only qdd depends on the inputs.
    inputs = {v for v in md.modelVariables if v.causality == "input"}
    for out in md.outputs:
        feeds = inputs & set(out.dependencies)
        if out.variable.name.startswith("qdd["):
            assert feeds == inputs
        else:
            assert not feeds, out.variable.name
    assert [d.variable.name for d in md.derivatives] == (
        [f"qd[{k}]" for k in range(1, 7)] + [f"qdd[{k}]" for k in range(1, 7)])


def test_every_variable_round_trips_through_the_binary() -> None:
    """Each value reference of the XML reaches its own slot of the C++ state: set every
    settable variable to a distinct value, read all of them back."""
    with Session(fmu.default_fmu()) as s:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        settable = [v for v in s.md.modelVariables
                    if v.type == "Real" and v.causality in ("input", "parameter")]
        values = {}
        for i, v in enumerate(settable):
            base = float(v.start)
            # distinct and still physical (inertias stay diagonal-dominant)
            values[v.name] = base * (1.0 + 1e-6 * (i + 1)) + (1e-9 * (i + 1) if base == 0 else 0)
        s.set(list(values), list(values.values()))
        got = s.get(list(values))
        assert np.array_equal(got, np.array(list(values.values())))
        # q follows q0 during initialization
        assert np.array_equal(s.get(s.names("q")), s.get(s.names("q0")))
        assert s.fmu.getInteger([0])[0] == 6


@pytest.mark.parametrize("dof", [1, 13, variables.MAX_DOF])
def test_any_dof(tmp_path: Path, dof: int) -> None:
    """The one binary serves chains of any length up to the compiled maximum."""
    n = dof
    robot = Robot(
        name=f"chain{n}", link_names=[f"l{k}" for k in range(n)],
        joint_names=[f"j{k}" for k in range(n)],
        joint_types=["revolute" if k % 3 else "prismatic" for k in range(n)],
        joint_origin=[[0.1, 0.0, 0.05]] * n, joint_rotation=[np.eye(3)] * n,
        axis=[[0, 0, 1] if k % 2 else [0, 1, 0] for k in range(n)],
        mass=[1.0 + 0.1 * k for k in range(n)], com=[[0.05, 0.01, 0.0]] * n,
        inertia=[np.diag([0.01, 0.02, 0.015])] * n,
    )
    path = fmu.build(robot, tmp_path / "chain.fmu")
    with zipfile.ZipFile(path) as z:
        assert "binaries/linux64/soacosim_robot.so" in z.namelist()
    q0 = np.linspace(-0.5, 0.5, n)
    with Session(path) as s:
        s.initialize(dict(zip(s.names("q0"), q0, strict=True)))
        tau = np.linspace(-1, 1, n)
        s.set(s.names("tau"), tau)
        assert np.allclose(s.get(s.names("qdd")), robot.forward_dynamics(q0, np.zeros(n), tau),
                           rtol=1e-12, atol=1e-12)
        s.fmu.doStep(0.0, 1e-3)
        assert np.all(np.isfinite(s.get(s.names("q"))))


def test_too_many_joints_rejected() -> None:
    with pytest.raises(ValueError, match="dof must be in 1..64"):
        variables.expand(["revolute"] * (variables.MAX_DOF + 1))
