"""Open a robot FMU with fmpy, with its log captured and its variables by name.

    with Session(path) as s:                       # co-simulation
        s.set(["tau[1]"], [10.0]); s.fmu.doStep(0.0, 1e-3); s.get(["q[1]"])

`Session.messages` collects (status, category, text) of every logger call. This is
the thin harness the tests, the benchmark and the CLI share.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from ctypes import c_double
from typing import Any

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


class Session:
    """One instance of an FMU (kind "CoSimulation" or "ModelExchange")."""

    def __init__(self, path: str | os.PathLike[str], kind: str = "CoSimulation",
                 instance_name: str = "robot", *, instantiate: bool = True,
                 unzipdir: str | None = None, guid: str | None = None,
                 logging: bool = False) -> None:
        self.path = str(path)
        self.md = read_model_description(self.path)
        self._own_dir = unzipdir is None
        self.unzipdir = unzipdir or extract(self.path, tempfile.mkdtemp(prefix="soafmu_"))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables
                   if v.type == "Real"}
        self.ivr = {v.name: v.valueReference for v in self.md.modelVariables
                    if v.type == "Integer"}
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[str, str, str]] = []
        cls = FMU2Slave if kind == "CoSimulation" else FMU2Model
        ident = (self.md.coSimulation if kind == "CoSimulation" else self.md.modelExchange)
        self.fmu = cls(guid=guid or self.md.guid, unzipDirectory=self.unzipdir,
                       modelIdentifier=ident.modelIdentifier, instanceName=instance_name)
        self.dof = sum(1 for name in self.vr if name.startswith("tau["))

        def log(env: Any, name: bytes, status: int, category: bytes, message: bytes) -> None:
            # The FMU passes each message as a printf format without arguments, '%'
            # escaped as '%%' (fmu/cpp/fmi2.cpp), so no varargs proxy is needed. (fmpy's
            # addLoggerProxy keeps one process-wide logger: a second caller's Python
            # callback would dangle in fmpy's default callbacks.)
            self.messages.append((STATUS[status] if 0 <= status < 6 else str(status),
                                  category.decode(), message.decode().replace("%%", "%")))

        # Keep both alive as long as the instance: the FMU holds pointers to them.
        self._logger = fmi2CallbackLoggerTYPE(log)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._logger
        if instantiate:
            self.fmu.instantiate(callbacks=self.callbacks, loggingOn=logging)

    # ------------------------------------------------------------------ helpers
    def refs(self, names: list[str]) -> list[int]:
        return [self.vr[n] for n in names]

    def names(self, base: str, count: int | None = None) -> list[str]:
        """["q[1]", ..., "q[n]"] (count defaults to the dof)."""
        return [f"{base}[{i + 1}]" for i in range(self.dof if count is None else count)]

    def set_integer(self, names: list[str], values: Any) -> None:
        self.fmu.setInteger([self.ivr[n] for n in names], [int(v) for v in np.ravel(values)])

    def set(self, names: list[str], values: Any) -> None:
        self.fmu.setReal(self.refs(names), [float(v) for v in np.ravel(values)])

    def get(self, names: list[str]) -> np.ndarray:
        return np.array(self.fmu.getReal(self.refs(names)))

    def set_states(self, x: Any) -> None:
        """Model exchange: the continuous states [q, qd]."""
        buf = (c_double * (2 * self.dof))(*np.ravel(x))
        self.fmu.setContinuousStates(buf, 2 * self.dof)

    def derivatives(self) -> np.ndarray:
        """Model exchange: [der(q), der(qd)] = [qd, qdd]."""
        buf = (c_double * (2 * self.dof))()
        self.fmu.getDerivatives(buf, 2 * self.dof)
        return np.array(buf)

    def initialize(self, start: dict[str, float] | None = None, t0: float = 0.0) -> None:
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()
        if start:
            self.set(list(start), list(start.values()))
        self.fmu.exitInitializationMode()

    def errors(self) -> list[str]:
        return [m for s, _c, m in self.messages if s in ("error", "fatal")]

    def warnings(self) -> list[str]:
        return [m for s, _c, m in self.messages if s == "warning"]

    def close(self) -> None:
        if self.fmu.component is not None:
            self.fmu.freeInstance()
            self.fmu.component = None
        else:
            self.fmu.freeLibrary()
        if self._own_dir:
            shutil.rmtree(self.unzipdir, ignore_errors=True)

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
