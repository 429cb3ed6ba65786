"""One small interface over an FMI 2.0 and an FMI 3.0 co-simulation instance (fmpy's
FMU2Slave / FMU3Slave), so that FMUBlock is written once for both versions.

An adapter knows two things of its FMI version:

- how the model description maps onto ports and parameters (`group`, `add_parameter`,
  `unsupported`): FMI 2.0 scalars named `base[i]` make a vector port, an FMI 3.0 variable
  is one port (an array a vector port of its size);
- how to drive the instance: `instantiate`, `initialize`, `reset`, `terminate`, `free`,
  `get_state` / `set_state`, and the hot calls as prepared callables on raw ctypes entry
  points (`getter`, `setter`, `do_step`), with the call names (`GET`, `SET`, `STEP`) that
  the error messages show. `entry_points` gives the native engine the same entry points,
  which it calls from C++ the way these callables do.
"""

from __future__ import annotations

import ctypes
import difflib
import re
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def size(v: Any) -> int:
    """Number of elements of a variable (FMI 3.0 arrays; 1 for a scalar)."""
    return int(np.prod(v.shape)) if getattr(v, "shape", None) else 1


def _no_parameter(block: str, key: str, names: Sequence[str]) -> ValueError:
    close = difflib.get_close_matches(key, sorted(names), n=4)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    return ValueError(f"block {block!r}: the FMU has no parameter {key!r}{hint}")


def _check_values(block: str, key: str, values: np.ndarray, want: int) -> None:
    if values.size != want:
        raise ValueError(f"block {block!r}: parameter {key!r} takes {want} values, "
                         f"got {values.size}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"block {block!r}: parameter {key!r} is not finite: "
                         f"{values.tolist()}")


class _Adapter:
    """What both versions share: the description, the fmpy slave and its raw calls."""

    version = 0
    SET = GET = STEP = ""  # the C names of the set, get and step functions
    SLAVE: Any = None

    def __init__(self, md: Any) -> None:
        self.md = md
        self.by_name = {v.name: v for v in md.modelVariables}
        self.slave: Any = None
        self._set = self._get = self._step = None

    @property
    def instantiated(self) -> bool:
        return self.slave is not None

    @property
    def component(self) -> Any:
        return self.slave.component

    def instantiate(self, unzipdir: str, instance_name: str) -> None:
        """Load the binary and instantiate it; keep its raw ctypes entry points (no
        per-call Python layer on the hot path)."""
        self.slave = self.SLAVE(guid=self.md.guid, unzipDirectory=unzipdir,
                                modelIdentifier=self.md.coSimulation.modelIdentifier,
                                instanceName=instance_name)
        self.slave.instantiate()
        fns = self.slave._functions
        self._set, self._get, self._step = fns[self.SET], fns[self.GET], fns[self.STEP]

    def reset(self) -> None:
        self.slave.reset()

    def terminate(self) -> None:
        self.slave.terminate()

    def free(self) -> None:
        try:
            self.slave.freeInstance()
        finally:
            self.slave = None

    def entry_points(self) -> tuple[int, int, int]:
        """The addresses of the raw set, get and step functions."""
        return tuple(int(ctypes.cast(fn, ctypes.c_void_p).value or 0)  # type: ignore[return-value]
                     for fn in (self._set, self._get, self._step))

    def unsupported(self) -> list[str]:
        """Names of input and output variables of a type the block cannot exchange."""
        return []


class Fmi2Adapter(_Adapter):
    """FMI 2.0: fmi2SetReal / fmi2GetReal / fmi2DoStep; scalar variables `base[i]`
    (1-based) make the vector `base`."""

    version = 2
    SET, GET, STEP = "fmi2SetReal", "fmi2GetReal", "fmi2DoStep"
    SLAVE = FMU2Slave

    def __init__(self, md: Any) -> None:
        super().__init__(md)
        self._param_values: list[tuple[int, float]] = []

    @staticmethod
    def group(variables: Sequence[Any]) -> dict[str, list[Any]]:
        """Group scalar variables into vector ports by their `name[i]` base, in index
        order."""
        groups: dict[str, list[tuple[int, Any]]] = {}
        for v in variables:
            m = INDEXED.match(v.name)
            base, idx = (m.group(1), int(m.group(2))) if m else (v.name, 1)
            groups.setdefault(base, []).append((idx, v))
        out: dict[str, list[Any]] = {}
        for base, items in groups.items():
            items.sort(key=lambda iv: iv[0])
            if [i for i, _ in items] != list(range(1, len(items) + 1)):
                raise ValueError(f"FMU variables {base}[...] are not indexed 1..{len(items)}")
            out[base] = [v for _, v in items]
        return out

    def add_parameter(self, block: str, key: str, value: Any) -> None:
        """`key` names a scalar, or the base of the scalars key[1], key[2], ... that a
        vector value sets."""
        values = np.atleast_1d(np.asarray(value, dtype=float))
        by_name = self.by_name
        if key in by_name:
            names = [key]
        elif f"{key}[1]" in by_name:  # a vector: key[1], key[2], ...
            names = []
            while f"{key}[{len(names) + 1}]" in by_name:
                names.append(f"{key}[{len(names) + 1}]")
        else:
            bases = {INDEXED.sub(r"\1", n) for n in by_name}  # q0[1] -> q0
            raise _no_parameter(block, key, list(bases | set(by_name)))
        for n in names:
            v = by_name[n]
            if v.causality not in ("parameter", "input"):
                raise ValueError(f"block {block!r}: {n!r} is not a parameter "
                                 f"(causality {v.causality})")
        _check_values(block, key, values, len(names))
        self._param_values.extend(
            (by_name[n].valueReference, float(x)) for n, x in zip(names, values, strict=True))

    def initialize(self, t0: float) -> None:
        """Start time, parameters, initialisation mode (the FMI 2.0 call sequence)."""
        fmu = self.slave
        fmu.setupExperiment(startTime=t0)
        fmu.enterInitializationMode()
        if self._param_values:
            vrs, vals = zip(*self._param_values, strict=True)
            fmu.setReal(list(vrs), list(vals))
        fmu.exitInitializationMode()

    def getter(self, vr: Any, nvr: int, buf: Any, nvalues: int) -> Callable[[], int]:
        """fmi2GetReal of `nvr` value references into `buf` (one value each)."""
        return partial(self._get, self.component, vr, nvr, buf)

    def setter(self, vr: Any, values: Any, width: int) -> Callable[[], int]:
        """fmi2SetReal of the value references `vr` from the double pointer `values`."""
        return partial(self._set, self.component, vr, len(vr), values)

    def do_step(self, t: float, h: float) -> int:
        return self._step(self.slave.component, t, h, 1)

    def get_state(self) -> Any:
        return self.slave.getFMUstate()

    def set_state(self, state: Any) -> None:
        self.slave.setFMUstate(state)


class Fmi3Adapter(_Adapter):
    """FMI 3.0: fmi3SetFloat64 / fmi3GetFloat64 / fmi3DoStep; each variable is its own
    port, arrays included; only Float64 inputs and outputs."""

    version = 3
    SET, GET, STEP = "fmi3SetFloat64", "fmi3GetFloat64", "fmi3DoStep"
    SLAVE = FMU3Slave

    def __init__(self, md: Any) -> None:
        super().__init__(md)
        self._param_arrays: dict[str, np.ndarray] = {}  # variable -> all its values

    def instantiate(self, unzipdir: str, instance_name: str) -> None:
        super().instantiate(unzipdir, instance_name)
        # fmi3DoStep's out-arguments, passed as the same pointers at every step.
        self._step_flags = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool())
        self._last_time = ctypes.c_double()
        self._step_out = (*(ctypes.pointer(f) for f in self._step_flags),
                          ctypes.pointer(self._last_time))

    def unsupported(self) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality in ("input", "output")
                and v.type != "Float64"]

    @staticmethod
    def group(variables: Sequence[Any]) -> dict[str, list[Any]]:
        return {v.name: [v] for v in variables}

    def add_parameter(self, block: str, key: str, value: Any) -> None:
        """`key` names a variable (an array takes all its values) or one element
        `array[i]` (1-based; the FMI 2.0 scalar name)."""
        values = np.atleast_1d(np.asarray(value, dtype=float))
        element = None
        by_name = self.by_name
        if key in by_name:
            v = by_name[key]
        elif (m := INDEXED.match(key)) and m.group(1) in by_name and by_name[m.group(1)].shape:
            v = by_name[m.group(1)]
            element = int(m.group(2)) - 1
            if not 0 <= element < size(v):
                raise ValueError(f"block {block!r}: {key!r}: index out of 1..{size(v)}")
        else:
            raise _no_parameter(block, key, list(by_name))
        if v.causality not in ("parameter", "input"):
            raise ValueError(f"block {block!r}: {v.name!r} is not a parameter "
                             f"(causality {v.causality})")
        if v.type not in ("Float64", "Int32", "Enumeration"):
            raise ValueError(f"block {block!r}: parameter {v.name!r} has type {v.type}, "
                             "not a number")
        _check_values(block, key, values, 1 if element is not None else size(v))
        if v.type != "Float64" and not np.all(values == np.round(values)):
            raise ValueError(f"block {block!r}: parameter {key!r} is an integer "
                             f"({v.type}), got {values.tolist()}")
        current = self._param_arrays.get(v.name)
        if current is None:  # start from the start values: an element sets only itself
            start = v.start if v.start is not None else [0.0] * size(v)
            start = start.split() if isinstance(start, str) else np.atleast_1d(start)
            current = np.asarray([float(x) for x in start], dtype=float)
            self._param_arrays[v.name] = current
        if element is None:
            current[:] = values
        else:
            current[element] = values[0]

    def initialize(self, t0: float) -> None:
        """Start time, parameters, initialisation mode (the FMI 3.0 call sequence)."""
        fmu = self.slave
        fmu.enterInitializationMode(startTime=t0)
        for vname, values in self._param_arrays.items():
            v = self.by_name[vname]
            if v.type == "Float64":
                fmu.setFloat64([v.valueReference], values.tolist())
            elif v.type == "Int32":
                fmu.setInt32([v.valueReference], [int(x) for x in values])
            else:  # Enumeration: set as Int64
                fmu.setInt64([v.valueReference], [int(x) for x in values])
        fmu.exitInitializationMode()

    def getter(self, vr: Any, nvr: int, buf: Any, nvalues: int) -> Callable[[], int]:
        """fmi3GetFloat64 of `nvr` variables (`nvalues` values) into `buf`."""
        return partial(self._get, self.component, vr, nvr, buf, nvalues)

    def setter(self, vr: Any, values: Any, width: int) -> Callable[[], int]:
        """fmi3SetFloat64 of the variables `vr` (`width` values) from `values`."""
        return partial(self._set, self.component, vr, len(vr), values, width)

    def do_step(self, t: float, h: float) -> int:
        return self._step(self.slave.component, t, h, True, *self._step_out)

    def get_state(self) -> Any:
        return self.slave.getFMUState()

    def set_state(self, state: Any) -> None:
        self.slave.setFMUState(state)


Adapter = Fmi2Adapter | Fmi3Adapter


def adapter(md: Any) -> Adapter:
    """The adapter of a co-simulation FMU's model description, by its FMI version."""
    return Fmi3Adapter(md) if md.fmiVersion.startswith("3.") else Fmi2Adapter(md)


__all__ = ["Adapter", "Fmi2Adapter", "Fmi3Adapter", "INDEXED", "adapter", "size"]
