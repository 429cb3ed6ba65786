"""Scenario files, the CLI and the thesis-study plumbing."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cosim.cli import main
from cosim.scenario import ScenarioError, build_diagram, check, load, shipped
from cosim.study import run_study
from cosim.thesis import RECOMMENDED_CASES, THESIS_CASES, acceptance


def test_shipped_scenarios_cover_the_thesis_study():
    names = {p.stem for p in shipped()}
    assert len(THESIS_CASES) == 14 and set(THESIS_CASES) <= names
    assert set(RECOMMENDED_CASES) <= names
    assert {"joint_pd_x1", "joint_slotine_x1.5"} <= names
    for name in names:
        sc = load(name)
        assert sc.name == name
        assert sc["controller"]["kp"] == 100.0 and sc["controller"]["kv"] == 20.0


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"controler": {}}, r"unknown field 'controler' \(did you mean 'controller'\?\)"),
        ({"controller": {"typ": "ctc"}}, r"unknown field \[controller\]\.typ \(did you mean "
                                         r"'type'\?\)"),
        ({"controller": {"type": "lqr"}}, r"\[controller\]\.type = 'lqr'; allowed values: "
                                          r"ctc, actc, pd, slotine"),
        ({"controller": {"kp": "big"}}, r"\[controller\]\.kp must be a number or a list"),
        ({"controller": {"kv": -1.0}}, r"\[controller\]\.kv must be > 0"),
        ({"controller": {"mass_factor": 0.0}}, r"\[controller\]\.mass_factor must be > 0"),
        ({"controller": {"m_min_factor": 2.0, "m_max_factor": 1.0}},
         r"m_min_factor < m_max_factor"),
        ({"master": {"step": 0.0}}, r"\[master\]\.step must be > 0"),
        ({"master": {"duration": "long"}}, r"\[master\]\.duration must be a finite number"),
        ({"master": {"log_every": 1.5}}, r"\[master\]\.log_every must be an integer"),
        ({"trajectory": {"type": "circle"}}, r"allowed values: sines, ellipse, quintic"),
        ({"limits": {"torque": "yes"}}, r"\[limits\]\.torque must be true, false or a list"),
        ({"robot": {"model": "urdf"}}, r"needs \[robot\]\.urdf"),
        ({"study": "both"}, r"study = 'both'; allowed values: joint, operational, custom"),
        ({"plant": {"start": "rest"}}, r"\[plant\]\.start must be 'trajectory' or a list"),
        ({"plant": 3}, r"\[plant\] must be a table"),
    ],
)
def test_bad_fields_name_the_path(raw, message):
    with pytest.raises(ScenarioError, match=message):
        check(raw)


def test_bad_per_joint_length_and_missing_file(tmp_path):
    sc = load("joint_ctc_x1").with_changes(controller={"kp": [1.0, 2.0]})
    with pytest.raises(ScenarioError, match=r"\[controller\]\.kp needs 1 or 6 values, got 2"):
        build_diagram(sc)
    with pytest.raises(ScenarioError, match="no scenario file .*shipped scenarios: "):
        load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller\ntype = 1")
    with pytest.raises(ScenarioError, match="bad.toml: not valid TOML"):
        load(bad)


def test_unreachable_trajectory_is_rejected_before_running():
    sc = load("ellipse_ctc_x1").with_changes(trajectory={"centre": [4.0, 0.0, 1.5]})
    with pytest.raises(ValueError, match="reach|singular|IK|unreachable"):
        build_diagram(sc)


def test_diagram_of_each_controller_validates():
    for name in ("joint_ctc_x1", "joint_actc_x1.5", "joint_pd_x1", "joint_slotine_x1.5"):
        d, ctx = build_diagram(load(name))
        order = [c.block for c in d.schedule()]
        assert order.index("plant") < order.index("limit"), name
        d.blocks["plant"].close()


def test_acceptance_rule():
    recs = [{"study": "joint", "mass_factor": 1.0, "controller": c, "rms_error_rad": 1e-4}
            for c in ("ctc", "actc")]
    recs += [{"study": "joint", "mass_factor": 2.0, "controller": "ctc", "rms_error_rad": 0.02},
             {"study": "joint", "mass_factor": 2.0, "controller": "actc",
              "rms_error_rad": 0.03}]
    checks = acceptance(recs)
    assert checks == {"joint x1: both small (< 1e-3 rad)": True,
                      "joint x2: ACTC below CTC": False}


def test_run_study_writes_summary_and_report(tmp_path):
    out = run_study(tmp_path, jobs=1, plot=True, cases=["joint_ctc_x1.5"], echo=lambda *_: None)
    rec = json.loads((tmp_path / "summary.json").read_text())[0]
    for key in ("study", "mass_factor", "controller", "rms_error_rad", "max_error_rad",
                "tip_rms_error_m", "saturation_ratio", "final_mass_error"):
        assert key in rec
    assert rec == out["records"][0] | {"figures": rec["figures"]}
    assert (rec["study"], rec["mass_factor"], rec["controller"]) == ("joint", 1.5, "ctc")
    assert rec["final_mass_error"] == pytest.approx(0.5)
    report = (tmp_path / "report.md").read_text()
    assert "| joint | x1.5 | ctc |" in report and "summary.png" in report
    for f in ("summary.png", "joint_ctc_x1.5/tracking.png", "joint_ctc_x1.5/result.parquet"):
        assert (tmp_path / f).stat().st_size > 0


def test_cli_run_diagram_and_help(tmp_path, capsys):
    sc = tmp_path / "short.toml"
    sc.write_text('name = "short"\nstudy = "operational"\n[trajectory]\ntype = "ellipse"\n'
                  '[controller]\ntype = "actc"\nmass_factor = 2.0\n[master]\nduration = 0.3\n')
    assert main(["run", str(sc), "--out", str(tmp_path / "o"), "--plot", "--quiet"]) == 0
    rec = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert rec["tip_rms_error_m"] > 0 and (tmp_path / "o" / "flange_path.png").exists()
    assert (tmp_path / "o" / "masses.png").exists()
    assert main(["diagram", "joint_ctc_x1"]) == 0
    assert "plant.q -> outer.q" in capsys.readouterr().out
    assert main(["diagram", "joint_ctc_x1", "--dot"]) == 0
    assert capsys.readouterr().out.startswith("digraph")
    bad = tmp_path / "bad.toml"
    bad.write_text('[controller]\ntype = "lqr"\n')
    assert main(["run", str(bad), "--out", str(tmp_path / "b")]) == 2
    assert "allowed values" in capsys.readouterr().err
    for cmd in (["--help"], ["run", "--help"], ["thesis", "--help"], ["diagram", "--help"],
                ["fmu", "--help"], ["analyze", "--help"]):
        with pytest.raises(SystemExit) as info:
            main(cmd)
        assert info.value.code == 0
        assert "usage: soacosim" in capsys.readouterr().out


def test_console_script_entry_point():
    out = subprocess.run([sys.executable, "-m", "cosim", "run", "--list"], capture_output=True,
                         text=True, check=True, cwd="/")
    assert "joint_actc_x1.5" in out.stdout.split()
    assert np.isfinite(1.0)
