"""The `fmu` command: build (robot / URDF), info, validate, each with --help."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from fmpy import read_model_description

from fmu.cli import register
from plant import Robot


def run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="soacosim")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(list(argv))
    return int(args.func(args))


@pytest.mark.parametrize("sub", ["build", "info", "validate"])
def test_help(sub: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        run("fmu", sub, "--help")
    assert e.value.code == 0
    assert "usage: soacosim fmu " + sub in capsys.readouterr().out


def test_build_info_validate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "IRB6620.fmu"
    assert run("fmu", "build", "--robot", "irb6620", "--out", str(out), "--q0",
               "0,0.3,0,0,0,0") == 0
    md = read_model_description(str(out))
    assert next(v for v in md.modelVariables if v.name == "q0[2]").start == "0.3"
    assert run("fmu", "info", str(out)) == 0
    text = capsys.readouterr().out
    assert "qdd[6]" in text and "rad/s2" in text and "link[3].Ixz" in text
    assert run("fmu", "validate", str(out)) == 0
    assert "no problems" in capsys.readouterr().out


def test_build_from_urdf(tmp_path: Path) -> None:
    urdf = Robot.irb6620().to_urdf(tmp_path / "irb.urdf")
    out = tmp_path / "fromurdf.fmu"
    assert run("fmu", "build", "--urdf", str(urdf), "--out", str(out)) == 0
    names = {v.name for v in read_model_description(str(out)).modelVariables}
    assert "tau[6]" in names and "tau[7]" not in names
