"""FMU guards (issue 9 item 9): bounded work per doStep, checksummed serialized states,
no NaN from finite input without an error, `fmu build` leaves nothing behind."""

from __future__ import annotations

import ctypes
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

import fmu
from fmu.runner import Session
from plant import Robot

ERROR = 3


def errors(s: Session) -> str:
    return " | ".join(m for st, _c, m in s.messages if st == "error")


def test_max_substeps_bounds_one_doStep() -> None:
    """doStep(0, 1e6) would take 1e9 RK4 substeps (about an hour): with max_substeps set
    low it fails at once, names the parameter, and the state stays at the step start."""
    with Session(fmu.default_fmu()) as s:
        assert s.variables["max_substeps"].start == "1000000"
        s.set_integer(["max_substeps"], [1000])
        s.initialize()
        q0 = s.get(s.names("q"))
        t0 = time.perf_counter()
        with pytest.raises(FMICallException) as info:
            s.fmu.doStep(0.0, 1e6)
        assert time.perf_counter() - t0 < 1.0
        assert info.value.status == ERROR
        assert "max_substeps = 1000" in errors(s) and "1000000000 substeps" in errors(s)
        assert np.array_equal(s.get(s.names("q")), q0)
    with Session(fmu.default_fmu()) as s:  # a step within the bound is taken
        s.set_integer(["max_substeps"], [1000])
        s.initialize()
        s.fmu.doStep(0.0, 1.0)  # 1000 substeps of 1 ms
        assert not errors(s)


def test_max_substeps_rejects_bad_values() -> None:
    with Session(fmu.default_fmu()) as s, pytest.raises(FMICallException):
        s.set_integer(["max_substeps"], [0])
    assert "max_substeps = 0: must be an integer >= 1" in errors(s)


def test_corrupted_serialized_state_is_refused() -> None:
    with Session(fmu.default_fmu()) as s:
        s.initialize()
        s.set(["tau[2]"], [300.0])
        s.fmu.doStep(0.0, 1e-3)
        blob = bytes(s.fmu.serializeFMUstate(s.fmu.getFMUstate()))
        good = s.fmu.deSerializeFMUstate(blob)  # intact: accepted
        s.fmu.setFMUstate(good)
        for offset in (20, len(blob) // 2, len(blob) - 1):  # time, a group, the checksum
            flipped = bytearray(blob)
            flipped[offset] ^= 0x10
            with pytest.raises(FMICallException) as info:
                s.fmu.deSerializeFMUstate(bytes(flipped))
            assert info.value.status == ERROR
            assert "corrupted (checksum mismatch)" in errors(s)
            s.messages.clear()
            s.fmu.setFMUstate(good)  # leaves the error state


def test_singular_mass_matrix_is_an_error_not_nan(tmp_path: Path) -> None:
    """A massless link (legal by itself) makes the mass matrix singular: doStep and
    fmi2GetDerivatives fail naming the link instead of returning NaN."""
    robot = Robot(name="pendulum", link_names=["bob"], joint_names=["hinge"],
                  joint_types=["revolute"], joint_origin=[[0, 0, 0]],
                  joint_rotation=[np.eye(3)], axis=[[0, 1, 0]], mass=[2.0],
                  com=[[0, 0, -0.5]], inertia=[np.eye(3) * 0.01])
    path = fmu.build(robot, tmp_path / "p.fmu", platforms=["linux64"], sources=False)
    zero = {"link[1].mass": 0.0, **{f"link[1].{c}": 0.0 for c in
                                    ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")}}
    with Session(path) as s:
        s.initialize(zero)
        with pytest.raises(FMICallException) as info:
            s.fmu.doStep(0.0, 1e-3)
        assert info.value.status == ERROR
        assert "singular mass matrix" in errors(s) and "joint 1" in errors(s)
    with Session(path, kind="ModelExchange") as s:
        s.initialize(zero)
        s.fmu.enterContinuousTimeMode()
        dx = (ctypes.c_double * 2)()
        with pytest.raises(FMICallException):
            s.fmu.getDerivatives(dx, 2)
        assert "singular mass matrix" in errors(s)
    with Session(path) as s:  # the directional derivative of qdd: an error, not NaN
        s.initialize(zero)
        with pytest.raises(FMICallException):
            s.fmu.getDirectionalDerivative(s.refs(["qdd[1]"]), s.refs(["tau[1]"]), [1.0])
        assert "singular mass matrix" in errors(s)


def test_build_leaves_nothing_behind(tmp_path: Path) -> None:
    robot = Robot.irb6620()
    with pytest.raises(ValueError):
        fmu.build(robot, tmp_path / "bad.fmu", q0=[float("nan")] * 6)
    with pytest.raises(ValueError):
        fmu.build(robot, tmp_path / "bad.fmu", platforms=["vax"])
    assert list(tmp_path.iterdir()) == []
    target = tmp_path / "existing"
    target.mkdir()
    (target / "keep.txt").write_text("x")
    proc = subprocess.run([sys.executable, "-m", "fmu", "build", "--out", str(target)],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert "is a directory" in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing"]
    assert [p.name for p in target.iterdir()] == ["keep.txt"]
