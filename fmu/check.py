"""Is an FMU's modelDescription.xml readable, and does the FMU accept its own start values?

`read_description(path)` reads the description as fmpy does, but a description that is
not well-formed XML or breaks the FMI schema (a start that is not a number, ...) raises
one ValueError line naming the file, the line and the variable, not lxml's or fmpy's
multi-line exception. `start_problems(path)` instantiates and initialises the FMU from its
complete unpacked tree (so it reads its own modelDescription.xml, as every importer's
instance does) and returns what the FMU refused, in its own words: the start values go
through the same checks as fmi2SetReal / fmi3SetFloat64 there (fmu/cpp/model.cpp).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any

from .log import InstanceLog

_LINE = re.compile(r"\(line (\d+)")
_NAME = re.compile(r'\bname="([^"]*)"')


def _variable_at(xml: list[str], line: int, exact: bool) -> str:
    """The variable declared on line `line` (1-based) of the description, or (not
    `exact`) the last one before it."""
    for text in reversed(xml[max(line - 1, 0) if exact else 0:max(line, 0)]):
        names = _NAME.findall(text)
        if names:
            return f" (variable {names[-1]!r})"
    return ""


def _xml_lines(path: Path) -> list[str]:
    try:
        with zipfile.ZipFile(path) as z:
            return z.read("modelDescription.xml").decode("utf-8", "replace").splitlines()
    except (OSError, KeyError, zipfile.BadZipFile):
        return []


def read_description(path: str | os.PathLike[str]) -> Any:
    """fmpy's ModelDescription of the FMU at `path`; ValueError (one line, naming the
    file, line and variable) when modelDescription.xml is malformed or invalid."""
    from fmpy import read_model_description

    path = Path(path)
    try:
        return read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - lxml, fmpy's ValidationError, bare Exception
        problems = getattr(exc, "problems", None) or [str(exc).splitlines()[0]
                                                       if str(exc) else type(exc).__name__]
        first = str(problems[0])
        m = _LINE.search(first)
        line = int(m.group(1)) if m else getattr(exc, "lineno", None)
        where = (_variable_at(_xml_lines(path), line, isinstance(exc, SyntaxError))
                 if line else "")
        what = ("is not well-formed XML" if isinstance(exc, SyntaxError)
                else "breaks the FMI schema")
        first = re.sub(r"^ERROR \(line \d+, column \d+\): ", "", first)
        at = f" at line {line}" if line else ""
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ValueError(f"{path}: modelDescription.xml {what}{at}{where}: {first}{more}"
                         ) from None


def _initialize(slave: Any, fmi3: bool, call: Any) -> None:
    if fmi3:
        call("fmi3EnterInitializationMode", slave.enterInitializationMode)
        call("fmi3ExitInitializationMode", slave.exitInitializationMode)
        call("fmi3Terminate", slave.terminate)
    else:
        call("fmi2SetupExperiment", slave.setupExperiment, startTime=0.0)
        call("fmi2EnterInitializationMode", slave.enterInitializationMode)
        call("fmi2ExitInitializationMode", slave.exitInitializationMode)
        call("fmi2Terminate", slave.terminate)


def start_problems(path: str | os.PathLike[str], md: Any | None = None) -> list[str]:
    """What the FMU refuses when a co-simulation instance of it is instantiated and
    initialised with its own start values: one line per refusal, in the FMU's words ([]
    when it accepts them all)."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    path = Path(path)
    md = md if md is not None else read_description(path)
    if md.coSimulation is None:
        return []
    fmi3 = md.fmiVersion.startswith("3.")
    unzipdir = extract(str(path), tempfile.mkdtemp(prefix="soafmu_check_"))
    log = InstanceLog("check", unzipdir, str(path), echo=False)
    problems: list[str] = []

    def call(name: str, fn: Any, *args: Any, **kwargs: Any) -> None:
        log.clear()
        try:
            fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception
            problems.append(log.explain(name, str(exc)).removeprefix("check: "))
            raise

    cls = FMU3Slave if fmi3 else FMU2Slave
    slave = cls(guid=md.guid, unzipDirectory=unzipdir,
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="check")
    try:
        if fmi3:
            call("fmi3InstantiateCoSimulation", slave.instantiate,
                 logMessage=log.fmi3_callback())
        else:
            call("fmi2Instantiate", slave.instantiate, callbacks=log.fmi2_callbacks())
        _initialize(slave, fmi3, call)
    except Exception:  # noqa: BLE001 - recorded in problems
        pass
    finally:
        if slave.component is not None:
            slave.freeInstance()
        else:
            slave.freeLibrary()
        shutil.rmtree(unzipdir, ignore_errors=True)
    return problems


__all__ = ["read_description", "start_problems"]
