"""Mismatched FMU and scenario robot (issue 9 item 5): the FMU carries a fingerprint of
the robot it was built from; another geometry or dof is refused, other parameters set."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fmu
from cosim.scenario import ScenarioError, build_diagram, load
from plant import Robot

ROOT = Path(__file__).resolve().parent.parent


def test_fingerprint_in_fmu_info_matches_the_robot() -> None:
    """The shipped FMU (built at install time by the JSON reader) and plant.Robot (numpy)
    give the same fingerprint; `fmu info` shows it."""
    fp = fmu.read_fingerprint(fmu.default_fmu())
    assert fp == {k: v for k, v in fmu.robot_fingerprint(Robot.irb6620()).items()}
    out = subprocess.run([sys.executable, "-m", "fmu", "info", str(fmu.default_fmu())],
                         capture_output=True, text=True, check=True).stdout
    assert f"fingerprint {fp['robot']}" in out and f"geometry {fp['geometry']}" in out
    heavier = fmu.robot_fingerprint(Robot.irb6620().scaled(1.5))
    assert heavier["geometry"] == fp["geometry"] and heavier["parameters"] != fp["parameters"]


def _robot_with_longer_arm() -> Robot:
    doc = json.loads((ROOT / "plant" / "data" / "irb6620.json").read_text())
    doc["links"][2]["origin_xyz"][2] += 0.05  # a 5 cm longer lower arm
    return Robot.from_dict(doc)


def test_scenario_refuses_an_fmu_of_another_robot(tmp_path: Path) -> None:
    other = fmu.build(_robot_with_longer_arm(), tmp_path / "other.fmu", platforms=["linux64"],
                      sources=False)
    sc = load("joint_ctc_x1").with_changes(plant={"fmu": str(other)})
    with pytest.raises(ScenarioError) as info:
        build_diagram(sc)
    msg = str(info.value)
    mine = fmu.robot_fingerprint(Robot.irb6620())
    theirs = fmu.read_fingerprint(other)
    assert str(other) in msg and mine["geometry"] in msg and theirs["geometry"] in msg


def test_scenario_sets_other_parameters_and_logs_it(tmp_path: Path,
                                                    caplog: pytest.LogCaptureFixture) -> None:
    heavy = fmu.build(Robot.irb6620().scaled(2.0), tmp_path / "heavy.fmu",
                      platforms=["linux64"], sources=False)
    sc = load("joint_ctc_x1").with_changes(plant={"fmu": str(heavy)},
                                           master={"duration": 0.05})
    with caplog.at_level(logging.INFO, logger="cosim.scenario"):
        d, ctx = build_diagram(sc)
    assert "set through the FMU's parameters" in ctx["fmu_note"]
    assert any("set through the FMU's parameters" in r.message for r in caplog.records)
    # The heavy FMU, with the scenario's parameters set, simulates the true robot.
    from cosim.master import Master

    res_heavy = Master(d, sc["master"]["step"]).run(0.05)
    d2, ctx2 = build_diagram(load("joint_ctc_x1").with_changes(master={"duration": 0.05}))
    assert ctx2["fmu_note"] == ""
    res_ref = Master(d2, sc["master"]["step"]).run(0.05)
    assert np.array_equal(res_heavy["plant.q"], res_ref["plant.q"])


def test_scenario_names_both_dofs(tmp_path: Path) -> None:
    pendulum = Robot(name="pendulum", link_names=["bob"], joint_names=["hinge"],
                     joint_types=["revolute"], joint_origin=[[0, 0, 0]],
                     joint_rotation=[np.eye(3)], axis=[[0, 1, 0]], mass=[2.0],
                     com=[[0, 0, -0.5]], inertia=[np.eye(3) * 0.01])
    path = fmu.build(pendulum, tmp_path / "p.fmu", platforms=["linux64"], sources=False)
    sc = load("joint_ctc_x1").with_changes(plant={"fmu": str(path)})
    with pytest.raises(ScenarioError,
                       match=r"p\.fmu has 1 joints \(pendulum\), the scenario's robot "
                             r"ABB IRB 6620-150-2\.2 has 6"):
        build_diagram(sc)


def test_an_fmu_replaced_at_the_same_path_is_read_anew(tmp_path: Path) -> None:
    """What is read from an FMU is remembered per process by the file's version (issue
    13: a study opens the same FMU in every run): a file rebuilt at the same path, here
    a 5 cm longer arm, is refused, not matched from the earlier read."""
    from cosim.fmu_block import FMUBlock

    path = tmp_path / "arm.fmu"
    fmu.build(Robot.irb6620(), path, platforms=["linux64"], sources=False)
    sc = load("joint_ctc_x1").with_changes(plant={"fmu": str(path)},
                                           master={"duration": 0.05})
    d, _ = build_diagram(sc)
    guid = d.blocks["plant"].md.guid
    first = fmu.read_fingerprint(path)
    first["geometry"] = "changed by the caller"  # a copy: the next reader is not affected
    assert fmu.read_fingerprint(path)["geometry"] != first["geometry"]
    fmu.build(_robot_with_longer_arm(), path, platforms=["linux64"], sources=False)
    assert FMUBlock(path).md.guid != guid
    with pytest.raises(ScenarioError, match="geometry"):
        build_diagram(sc)
