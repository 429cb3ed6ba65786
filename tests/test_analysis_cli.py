"""The `soacosim analyze` command: flags, scenario keys, analysis.json and figures."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from cosim import analysis
from cosim.cli import analyze as an


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="soacosim")
    sub = parser.add_subparsers(dest="command", required=True)
    an.register(sub)
    return parser.parse_args(argv)


def test_help_explains_every_flag(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        parse(["analyze", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in ("SCENARIO", "--kp", "--kv", "--ts", "--delay", "--alpha", "--q", "--step",
                 "--duration", "--fmu", "--core", "--out"):
        assert flag.lower() in text.lower()
    for key in ("[controller]", "mass_factor", "[master]"):
        assert key in text


def test_default_run_writes_json_and_figures(tmp_path, capsys) -> None:
    out = tmp_path / "out"
    assert an.main(["analyze", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "alpha_max" in table and "MIMO" in table
    res = json.loads((out / "analysis.json").read_text())
    assert res["settings"]["kp"] == [100.0] * 6 and res["settings"]["delay"] == 1
    assert res["settings"]["ts"] == 1e-3 and res["settings"]["alpha"] == 1.0
    assert res["plant_linearization"] == "fmu"
    assert len(res["joints"]) == 6
    for j in res["joints"]:
        for key in ("gain_margin", "phase_margin_deg", "bandwidth", "poles", "damping",
                    "natural_frequency", "dominant_wn", "dominant_zeta"):
            assert key in j["sampled"]
        assert j["alpha_max"] == j["sampled"]["gain_margin"]     # alpha = 1
    assert res["step"]["relative_deviation"] <= 0.02 and not res["step"]["saturated"]
    for eig in res["mimo"]["eigenvalues"]:
        assert math.hypot(eig[0] + 10.0, eig[1]) <= 1e-5
    for name in res["figures"]:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_scenario_keys_and_overrides(tmp_path) -> None:
    scen = tmp_path / "s.toml"
    scen.write_text("[controller]\ntype = 'actc'\nkp = 400.0\nkv = 40.0\nmass_factor = 3.0\n"
                    "[plant]\nmass_factor = 2.0\n[master]\nstep = 0.002\n")
    got = analysis._read_scenario(scen)
    assert got["kp"] == 400.0 and got["kv"] == 40.0 and got["ts"] == 0.002
    assert got["alpha"] == 1.5              # controller masses relative to the plant's
    assert got["controller_type"] == "actc"
    out = tmp_path / "o"
    assert an.main(["analyze", str(scen), "--kv", "45", "--step", "0", "--core",
                    "--out", str(out)]) == 0
    res = json.loads((out / "analysis.json").read_text())
    s = res["settings"]
    assert s["kp"] == [400.0] * 6 and s["kv"] == [45.0] * 6
    assert s["alpha"] == 1.5 and s["ts"] == 0.002
    assert res["step"] is None
    assert any("no plant FMU" in f for f in res["flags"])
    assert any("frozen" in f for f in res["flags"])


def test_shipped_scenario_by_name(tmp_path) -> None:
    got = analysis._read_scenario("joint_ctc_x1.5")
    assert got["alpha"] == 1.5 and got["ts"] == 1e-3


def test_unstable_settings_are_flagged_with_exit_status(tmp_path, capsys) -> None:
    out = tmp_path / "u"
    assert an.main(["analyze", "--kp", "-100", "--out", str(out)]) == 1
    text = capsys.readouterr().out
    assert "UNSTABLE" in text
    res = json.loads((out / "analysis.json").read_text())
    assert all(j["sampled"]["gain_margin"] is None for j in res["joints"])
    assert res["mimo"]["stable"] is False
    assert any("skipped" in f for f in res["flags"])
    # alpha beyond alpha_max (1.8 at omega_n = 2 pi 40 Hz, notes section 6)
    assert an.main(["analyze", "--kp", "63165.47", "--kv", "502.65", "--alpha", "2.0",
                    "--step", "0", "--out", str(out)]) == 1
    res = json.loads((out / "analysis.json").read_text())
    assert res["mimo"]["sampled_stable"] is False
    assert res["alpha_max"] == pytest.approx(1.84, abs=0.01)


def test_bad_inputs_are_clear_errors(tmp_path, capsys) -> None:
    assert an.main(["analyze", "--q", "0,0,2.5,0,0,0", "--out", str(tmp_path)]) == 2
    assert "q[3]" in capsys.readouterr().err
    assert an.main(["analyze", "--alpha", "0", "--out", str(tmp_path)]) == 2
    assert "alpha" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller\nkp=")
    assert an.main(["analyze", str(bad), "--out", str(tmp_path)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert an.main(["analyze", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    with pytest.raises(SystemExit):
        parse(["analyze", "--kp", "1,x", "--out", "d"])
