"""range_policy and the limit parameters (issue 11 item 4); start values from the XML."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

import fmu
from fmu.runner import Session
from plant import Robot


def free_fall(path: Path, policy: int | None, seconds: float) -> tuple[Session, float, str]:
    """Zero torque from q0 = 0 at 1 ms steps; (session, time reached, error message)."""
    s = Session(path)
    if policy is not None:
        s.set_integer(["range_policy"], [policy])
    s.initialize({f"q0[{k}]": 0.0 for k in range(1, 7)})
    t, err = 0.0, ""
    try:
        for k in range(int(round(seconds / 1e-3))):
            s.fmu.doStep(k * 1e-3, 1e-3)
            t = (k + 1) * 1e-3
    except FMICallException as exc:
        err = f"status {exc.status}"
    return s, t, err


def test_default_free_fall_runs_10_s_with_status_ok() -> None:
    """The reference importer (fmusim) stops at the first non-OK status: under the default
    policy (log) the free fall of the IRB 6620 runs to 10 s, every excursion logged once
    with status OK; under `error` it stops at the first one with fmi2Error."""
    md = read_model_description(str(fmu.default_fmu()))
    assert next(v.start for v in md.modelVariables if v.name == "range_policy") == "1"
    s, t, err = free_fall(fmu.default_fmu(), None, 10.0)
    with s:
        assert (t, err) == (10.0, "")
        assert not [m for st, _c, m in s.messages if st != "ok"]
        logged = [m for st, c, m in s.messages if c == "logLimits"]
        assert logged and all(st == "ok" for st, c, _m in s.messages if c == "logLimits")
        q = s.get(s.names("q"))
    # It really left the ranges (q_max[2] etc. are the robot's limits, Table 6.2).
    lim = Robot.irb6620().joint_limits.position
    assert np.any((q < lim[:, 0]) | (q > lim[:, 1]))
    assert any("left the joint range" in m for m in logged)
    assert any("exceeds the speed limit" in m for m in logged)
    s, t, err = free_fall(fmu.default_fmu(), 3, 10.0)
    with s:
        assert err == "status 3" and 0.0 < t < 10.0
        text = [m for st, _c, m in s.messages if st == "error"]
        assert len(text) == 1 and "range_policy = 3" in text[0]


def test_torque_limit_reported_once_per_excursion() -> None:
    with Session(fmu.default_fmu()) as s:
        tau_max = float(s.variables["tau_max[2]"].start)
        assert s.variables["tau_max[2]"].unit == "N.m"
        s.initialize()
        for k, tau in enumerate([2 * tau_max, 2 * tau_max, 0.0, -2 * tau_max]):
            s.set(["tau[2]"], [tau])
            s.fmu.doStep(k * 1e-3, 1e-3)
        over = [m for _st, _c, m in s.messages if "tau[2]" in m and "torque limit" in m]
        assert len(over) == 2  # two excursions


def _edit_start(src: Path, dst: Path, name: str, value: str) -> None:
    """Copy an FMU, changing one variable's start in modelDescription.xml."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                pattern = (r'(<ScalarVariable name="' + re.escape(name) +
                           r'"[^>]*>\s*<(?:Real|Integer) start=")[^"]*(")')
                text, count = re.subn(pattern, r"\g<1>" + value + r"\g<2>", text)
                assert count == 1, name
                data = text.encode()
            zout.writestr(item, data)


def test_edited_start_in_the_xml_changes_the_simulation(tmp_path: Path) -> None:
    """A tool that edits a parameter's start in modelDescription.xml is honoured: the
    edited FMU simulates like the original with that parameter set through fmi2SetReal."""
    src = fmu.default_fmu()
    edited = tmp_path / "edited.fmu"
    _edit_start(src, edited, "link[3].mass", "150.0")

    def run(path: Path, set_mass: float | None) -> np.ndarray:
        with Session(path) as s:
            s.initialize({"link[3].mass": set_mass} if set_mass is not None else None)
            for k in range(200):
                s.fmu.doStep(k * 1e-3, 1e-3)
            return s.get(s.names("q"))

    q_orig, q_edit, q_set = run(src, None), run(edited, None), run(src, 150.0)
    assert np.max(np.abs(q_edit - q_orig)) > 1e-4
    assert np.array_equal(q_edit, q_set)
    # An Integer start (range_policy) is read as well.
    strict = tmp_path / "strict.fmu"
    _edit_start(src, strict, "range_policy", "3")
    s, t, err = free_fall(strict, None, 2.0)
    with s:
        assert err == "status 3" and t < 2.0
    # A bad start is refused at instantiation, naming the variable and the file.
    bad = tmp_path / "bad.fmu"
    _edit_start(src, bad, "link[2].mass", "-1")
    s = Session(bad, instantiate=False)
    with s, pytest.raises(Exception, match="instantiate"):
        s.fmu.instantiate(callbacks=s.callbacks)
    text = " ".join(m for _st, _c, m in s.messages)
    assert "modelDescription.xml: start value of link[2].mass = -1: must be >= 0" in text
