"""One reader of parameter start values for both FMI versions (fmu/cpp/model.cpp,
Robot::read_start_values), and the shape of the fmu/ package.

The FMI 2.0 and FMI 3.0 FMUs of the IRB 6620 are unpacked, a start in their
modelDescription.xml is edited, and the binary is instantiated directly (fmpy's reader is
not asked about the edited file: a wrong value reference would stop it first). An edit
must reach the instance the same way in both versions, and a bad start must be refused
with the same message.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave, fmi3LogMessageCallback

import fmu

FMU_DIR = Path(__file__).resolve().parent.parent / "fmu"  # the sources, not the installed copy


class Instance:
    """The IRB 6620 FMU of FMI version `fmi`, unpacked into `folder` with the start of
    each variable in `starts` (name -> start text) replaced, instantiated for
    co-simulation; `error` holds the log when instantiation was refused."""

    def __init__(self, fmi: int, folder: Path, starts: dict[str, str] | None = None,
                 value_references: dict[str, str] | None = None) -> None:
        self.fmi = fmi
        zipfile.ZipFile(fmu.default_fmu(fmi=fmi)).extractall(folder)
        xml = folder / "modelDescription.xml"
        text = xml.read_text()
        self.token = re.search(r' (?:guid|instantiationToken)="([^"]+)"', text).group(1)
        self.vr = {m.group(1): int(m.group(2)) for m in
                   re.finditer(r' name="([^"]+)" valueReference="(\d+)"', text)}
        for name, start in (starts or {}).items():
            text = _edit(text, fmi, name, "start", start)
        for name, vr in (value_references or {}).items():
            text = _edit(text, fmi, name, "valueReference", vr)
        xml.write_text(text)
        self.messages: list[str] = []
        self.error = ""
        self.slave = (FMU2Slave if fmi == 2 else FMU3Slave)(
            guid=self.token, unzipDirectory=str(folder), modelIdentifier="soacosim_robot",
            instanceName="robot")
        try:
            if fmi == 2:
                def log2(_env, _name, _status, _category, message):
                    self.messages.append(message.decode().replace("%%", "%"))

                self._logger = fmi2CallbackLoggerTYPE(log2)
                self._callbacks = fmi2CallbackFunctions()
                self._callbacks.logger = self._logger
                self.slave.instantiate(callbacks=self._callbacks)
            else:
                def log3(_env, _status, _category, message):
                    self.messages.append(message.decode())

                self._logger = fmi3LogMessageCallback(log3)
                self.slave.instantiate(logMessage=self._logger)
        except Exception:
            self.error = " ".join(self.messages)
            self.slave = None

    def real(self, name: str, count: int = 1) -> np.ndarray:
        """FMI 2.0 `name[1..count]` (or `name` itself) / the FMI 3.0 variable `name`."""
        if self.fmi == 3:
            return np.array(self.slave.getFloat64([self.vr[name]], count))
        names = [name] if count == 1 and name in self.vr else \
            [f"{name}[{k}]" for k in range(1, count + 1)]
        return np.array(self.slave.getReal([self.vr[n] for n in names]))

    def reset(self) -> None:
        if self.fmi == 2:
            self.slave.reset()
        else:
            assert self.slave.fmi3Reset(self.slave.component) == 0

    def close(self) -> None:
        if self.slave is not None:
            self.slave.freeInstance()


def _edit(text: str, fmi: int, name: str, attribute: str, value: str) -> str:
    """`text` with attribute `attribute` of variable `name` (FMI 2.0: its <Real> or
    <Integer> for `start`) replaced."""
    head = (r'<ScalarVariable name="' + re.escape(name) + r'"[^>]*>\s*<(?:Real|Integer)'
            if fmi == 2 and attribute == "start" else
            r'<\w+ name="' + re.escape(name) + r'"')
    pattern = "(" + head + r'[^>]*? ' + attribute + r'=")[^"]*(")'
    text, count = re.subn(pattern, r"\g<1>" + value + r"\g<2>", text, count=1)
    assert count == 1, (name, attribute)
    return text


def _why(error: str) -> str:
    """The reason in an instantiation error, without the function and the folder."""
    assert "modelDescription.xml: " in error, error
    return error.split("modelDescription.xml: ", 1)[1]


Q0 = [0.25, 0.5, -0.25, 0.1, 0.2, 0.3]


def test_an_edited_start_reaches_both_versions_alike(tmp_path: Path) -> None:
    """A scalar start, a joint array's starts (FMI 3.0: one variable with six values; FMI
    2.0: six scalars) and an Integer / Enumeration start, edited in the XML, are what the
    instance holds after instantiation and after a reset, in both versions."""
    two = {"link[3].mass": "150.5", "range_policy": "2",
           **{f"q0[{k}]": repr(x) for k, x in enumerate(Q0, 1)}}
    three = {"link[3].mass": "150.5", "range_policy": "2",
             "q0": " ".join(repr(x) for x in Q0)}
    a = Instance(2, tmp_path / "fmi2", two)
    b = Instance(3, tmp_path / "fmi3", three)
    try:
        assert not a.error and not b.error, (a.error, b.error)
        for s in (a, b):
            for _ in range(2):  # as instantiated, then after a reset: the edited defaults
                s.slave.enterInitializationMode()
                assert s.real("link[3].mass")[0] == 150.5
                assert np.array_equal(s.real("q0", 6), Q0)
                policy = (s.slave.getInteger([s.vr["range_policy"]]) if s.fmi == 2 else
                          s.slave.getInt64([s.vr["range_policy"]], 1))
                assert list(policy) == [2]
                s.slave.exitInitializationMode()
                assert np.array_equal(s.real("q", 6), Q0)
                s.reset()
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("name, start, why", [
    ("link[2].mass", "-1", "start value of link[2].mass = -1: must be >= 0"),
    ("link[2].mass", "heavy", "parameter 'link[2].mass': bad start 'heavy'"),
    ("h_internal", "0", "start value of h_internal = 0: the internal step must be > 0"),
    ("range_policy", "7", "start value of range_policy = 7: must be 0 (ignore), 1 (log), "
     "2 (warning) or 3 (error)"),
    # A scalar's start is one number in both versions.
    ("link[2].mass", "1 2", "parameter 'link[2].mass' has 2 start values, expected 1"),
])
def test_a_bad_start_is_refused_with_one_message(tmp_path: Path, name: str, start: str,
                                                 why: str) -> None:
    a = Instance(2, tmp_path / "fmi2", {name: start})
    b = Instance(3, tmp_path / "fmi3", {name: start})
    assert a.slave is None and b.slave is None
    assert _why(a.error) == _why(b.error) == why
    assert str(tmp_path / "fmi2" / "modelDescription.xml") in a.error


def test_a_value_reference_of_no_parameter_is_refused_alike(tmp_path: Path) -> None:
    """link[2].mass declared with tau's value reference (an input) in both versions."""
    a = Instance(2, tmp_path / "fmi2", value_references={"link[2].mass": "0"})
    b = Instance(3, tmp_path / "fmi3", value_references={"link[2].mass": "0"})
    assert _why(a.error) == _why(b.error) == (
        "parameter 'link[2].mass' has value reference 0, which is not a parameter of this FMU")


@pytest.mark.parametrize("start, count", [("1 2 3", 3), ("0 0 0 0 0 0 9", 7)])
def test_an_fmi3_array_start_has_one_value_per_element(tmp_path: Path, start: str,
                                                       count: int) -> None:
    b = Instance(3, tmp_path / "fmi3", {"q0": start})
    assert _why(b.error) == f"parameter 'q0' has {count} start values, expected 6"
    b = Instance(3, tmp_path / "fmi3b", {"q0": "0 0 x 0 0 0"})
    assert _why(b.error) == "parameter 'q0': bad start 'x'"


def test_whitespace_around_a_start_is_allowed(tmp_path: Path) -> None:
    """xs:double collapses whitespace: ' 5 ' is 5 in both versions."""
    a = Instance(2, tmp_path / "fmi2", {"link[2].mass": " 5 "})
    b = Instance(3, tmp_path / "fmi3", {"link[2].mass": " 5 "})
    try:
        a.slave.enterInitializationMode()
        b.slave.enterInitializationMode()
        assert a.real("link[2].mass")[0] == b.real("link[2].mass")[0] == 5.0
    finally:
        a.close()
        b.close()


# ---------------------------------------------------------------------- package shape


def test_the_fmi_layers_do_not_read_the_description() -> None:
    """modelDescription.xml is read by model.cpp alone (Robot::read_start_values), so the
    two FMI versions cannot parse their starts differently."""
    for layer in ("fmi2.cpp", "fmi3.cpp"):
        text = (FMU_DIR / "cpp" / layer).read_text()
        assert "ifstream" not in text and "xml_attr" not in text, layer
