"""Scenarios with a real URDF robot: `[plant] urdf, tip, lock` (issue 10), the FMU of exactly
that model built for the run, and the field errors."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from cosim.runner import run_scenario
from cosim.scenario import ScenarioError, load, robot_of

_spec = importlib.util.spec_from_file_location(
    "robot_corpus", Path(__file__).parent / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

PANDA = corpus.ROBOTS / corpus.CORPUS["panda"][0]


def scenario(tmp_path: Path, plant: str) -> Path:
    p = tmp_path / "panda_ctc.toml"
    p.write_text(f"""name = "panda_ctc"
[plant]
urdf = "{PANDA}"
{plant}
[trajectory]
type = "sines"
preset = "none"
amplitude = 0.1
frequency_hz = 0.5
offset = [0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.0]
[limits]
torque = false
[master]
duration = 0.05
""")
    return p


def test_panda_scenario_runs_ctc(tmp_path):
    sc = load(scenario(tmp_path, 'tip = "panda_hand_tcp"\nlock = { panda_finger_joint1 = 0.02 }'))
    robot = robot_of(sc)
    assert robot.dof == 7 and robot.locked["panda_finger_joint2"] == 0.02
    _, rec = run_scenario(sc, progress=False)
    # CTC with the exact model of the plant (the FMU built from the same Robot): the error
    # stays at the integration level.
    assert np.isfinite(rec["rms_error_rad"]) and rec["rms_error_rad"] < 1e-4


def test_bad_urdf_fields_name_the_field(tmp_path):
    with pytest.raises(ScenarioError, match=r"\[plant\].lock must be a table"):
        robot_of(load(scenario(tmp_path, 'tip = "panda_hand_tcp"\nlock = 3')))
    with pytest.raises(ScenarioError, match=r"\[plant\].urdf: .*pass tip= one of"):
        robot_of(load(scenario(tmp_path, "")))
    with pytest.raises(ScenarioError, match=r"\[plant\].urdf: .*lock: 'nope' is not a joint"):
        robot_of(load(scenario(tmp_path, 'tip = "panda_hand_tcp"\nlock = { nope = 1.0 }')))
