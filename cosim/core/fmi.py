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

from fmu.log import InstanceLog

INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


class FMUError(RuntimeError):
    """An FMI call failed; one line: the instance, the call and what the FMU logged as the
    reason (the variable and value it refused). `setup`: it failed while instantiating or
    initialising (a bad FMU or start value), not while the simulation ran."""

    def __init__(self, message: str, *, setup: bool = False) -> None:
        super().__init__(message)
        self.setup = setup

    def __reduce__(self) -> tuple[Any, ...]:  # picklable: study workers send it back
        return (_fmu_error, (str(self), self.setup))


def _fmu_error(message: str, setup: bool) -> FMUError:
    return FMUError(message, setup=setup)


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


def _check_integer(block: str, key: str, vtype: str, x: float) -> None:
    if vtype not in ("Real", "Float64") and x != round(x):
        raise ValueError(f"block {block!r}: parameter {key!r} is an integer ({vtype}), "
                         f"got {x:g}")
    if vtype == "Boolean" and x not in (0, 1):
        raise ValueError(f"block {block!r}: parameter {key!r} is a Boolean: give 0 or 1 "
                         f"(or false / true), got {x:g}")


def _start_array(v: Any, source: str) -> np.ndarray:
    """An FMI 3.0 variable's start values as an array of its size; ValueError naming the
    FMU file `source` and the variable when the description's start is not that many
    numbers."""
    start = v.start if v.start is not None else [0.0] * size(v)
    words = start.split() if isinstance(start, str) else list(np.atleast_1d(start))
    try:
        values = np.asarray([float(x) for x in words], dtype=float)
    except ValueError:
        raise ValueError(f"{source}: modelDescription.xml: variable {v.name!r}: start "
                         f"{start!r} is not a list of numbers") from None
    if values.size != size(v):
        raise ValueError(f"{source}: modelDescription.xml: variable {v.name!r} has {values.size} "
                         f"start values, its dimensions say {size(v)}")
    return values


class _Adapter:
    """What both versions share: the description, the fmpy slave and its raw calls."""

    version = 0
    SET = GET = STEP = ""  # the C names of the set, get and step functions
    INSTANTIATE = RESET = TERMINATE = ""  # ... of the lifecycle calls
    SLAVE: Any = None

    def __init__(self, md: Any, source: str = "the FMU") -> None:
        self.md = md
        self.source = source  # the FMU file, for messages
        self.by_name = {v.name: v for v in md.modelVariables}
        self.slave: Any = None
        self.log = InstanceLog("")
        self._set = self._get = self._step = None

    @property
    def instantiated(self) -> bool:
        return self.slave is not None

    @property
    def component(self) -> Any:
        return self.slave.component

    def call(self, name: str, fn: Callable[..., Any], *args: Any, setup: bool = False,
             **kwargs: Any) -> Any:
        """fn(*args, **kwargs), an fmpy call of the FMI function `name`; when it fails, an
        FMUError quoting what the FMU logged about it."""
        self.log.clear()
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception on instantiate
            raise FMUError(self.log.explain(name, str(exc)), setup=setup) from None

    def failure(self, name: str, status: int, t: float) -> FMUError:
        """The FMUError of a hot-path call `name` that returned `status` at time t."""
        err = FMUError(self.log.explain(name, f"failed with status {status}") +
                       f" (at t = {t:.6g} s)")
        self.log.clear()
        return err

    def instantiate(self, unzipdir: str, instance_name: str, label: str | None = None
                    ) -> None:
        """Load the binary and instantiate it; keep its raw ctypes entry points (no
        per-call Python layer on the hot path). The FMU's messages go to `self.log`
        (paths in the unpacked folder shown as `label`, the FMU file)."""
        self.log = InstanceLog(instance_name, unzipdir, label)
        slave = self.SLAVE(guid=self.md.guid, unzipDirectory=unzipdir,
                           modelIdentifier=self.md.coSimulation.modelIdentifier,
                           instanceName=instance_name)
        try:
            self.call(self.INSTANTIATE, self._instantiate, slave, setup=True)
        except BaseException:
            slave.freeLibrary()  # no instance: nothing to terminate or free after this
            raise
        self.slave = slave
        fns = slave._functions
        self._set, self._get, self._step = fns[self.SET], fns[self.GET], fns[self.STEP]

    def reset(self) -> None:
        self.call(self.RESET, self.slave.reset)

    def terminate(self) -> None:
        self.call(self.TERMINATE, self.slave.terminate)

    def _instantiate(self, slave: Any) -> None:
        raise NotImplementedError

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

    def dtype(self, v: Any) -> np.dtype:
        """The numpy type of a port of variable `v`."""
        return np.dtype(np.float64)

    def getter_of(self, vtype: str, vr: Any, buf: Any) -> Callable[[], int]:
        """The get call of a non-float type (FMI 2.0 only)."""
        raise ValueError(f"{self.source}: {vtype} variables are not exchanged with FMI "
                         f"{self.version}.0 FMUs yet")

    setter_of = getter_of


class Fmi2Adapter(_Adapter):
    """FMI 2.0: fmi2SetReal / fmi2GetReal / fmi2DoStep; scalar variables `base[i]`
    (1-based) make the vector `base`."""

    version = 2
    SET, GET, STEP = "fmi2SetReal", "fmi2GetReal", "fmi2DoStep"
    INSTANTIATE, RESET, TERMINATE = "fmi2Instantiate", "fmi2Reset", "fmi2Terminate"
    SLAVE = FMU2Slave
    # How a parameter of each type is set (FMI 2.0 has one call per base type).
    _SETTERS = {"Real": "setReal", "Integer": "setInteger", "Enumeration": "setInteger",
               "Boolean": "setBoolean"}
    # A port's numpy type and the C base of its get / set calls, per FMI 2.0 type (an
    # Enumeration goes through the Integer calls; fmi2Boolean is a C int).
    _DTYPES = {"Real": np.float64, "Integer": np.int32, "Enumeration": np.int32,
              "Boolean": np.bool_}
    _BASE = {"Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}

    def __init__(self, md: Any, source: str = "the FMU") -> None:
        super().__init__(md, source)
        # type -> (value reference, value, variable name)
        self._param_values: dict[str, list[tuple[int, Any, str]]] = {}

    def _instantiate(self, slave: Any) -> None:
        slave.instantiate(callbacks=self.log.fmi2_callbacks())

    def dtype(self, v: Any) -> np.dtype:
        return np.dtype(self._DTYPES[v.type])

    def getter_of(self, vtype: str, vr: Any, buf: Any) -> Callable[[], int]:
        """fmi2GetInteger / fmi2GetBoolean of the value references `vr` into the C int
        buffer `buf`."""
        fn = self.slave._functions[f"fmi2Get{self._BASE[vtype]}"]
        return partial(fn, self.component, vr, len(vr), buf)

    def setter_of(self, vtype: str, vr: Any, values: Any) -> Callable[[], int]:
        """fmi2SetInteger / fmi2SetBoolean of the value references `vr` from the C int
        pointer `values`."""
        fn = self.slave._functions[f"fmi2Set{self._BASE[vtype]}"]
        return partial(fn, self.component, vr, len(vr), values)

    def call_name(self, vtype: str, get: bool) -> str:
        """The C name of the get or set call of FMI type `vtype`."""
        base = "Real" if vtype == "Real" else self._BASE[vtype]
        return f"fmi2{'Get' if get else 'Set'}{base}"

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
            if v.type not in self._SETTERS:
                raise ValueError(f"block {block!r}: parameter {n!r} has type {v.type}, "
                                 "not a number")
        _check_values(block, key, values, len(names))
        for n, x in zip(names, values, strict=True):
            v = by_name[n]
            _check_integer(block, n, v.type, x)
            value = float(x) if v.type == "Real" else bool(x) if v.type == "Boolean" \
                else int(x)
            self._param_values.setdefault(v.type, []).append((v.valueReference, value, n))

    def initialize(self, t0: float) -> None:
        """Start time, parameters (each with the call of its type: fmi2SetReal,
        fmi2SetInteger, fmi2SetBoolean), initialisation mode (the FMI 2.0 call sequence)."""
        fmu, call = self.slave, self.call
        call("fmi2SetupExperiment", fmu.setupExperiment, startTime=t0, setup=True)
        call("fmi2EnterInitializationMode", fmu.enterInitializationMode, setup=True)
        for vtype, pairs in self._param_values.items():
            method = self._SETTERS[vtype]
            vrs, vals, names = zip(*pairs, strict=True)
            call(f"fmi2S{method[1:]}({', '.join(names)}: {vtype})", getattr(fmu, method),
                 list(vrs), list(vals), setup=True)
        call("fmi2ExitInitializationMode", fmu.exitInitializationMode, setup=True)

    def getter(self, vr: Any, nvr: int, buf: Any, nvalues: int) -> Callable[[], int]:
        """fmi2GetReal of `nvr` value references into `buf` (one value each)."""
        return partial(self._get, self.component, vr, nvr, buf)

    def setter(self, vr: Any, values: Any, width: int) -> Callable[[], int]:
        """fmi2SetReal of the value references `vr` from the double pointer `values`."""
        return partial(self._set, self.component, vr, len(vr), values)

    def do_step(self, t: float, h: float) -> int:
        return self._step(self.slave.component, t, h, 1)

    def get_state(self) -> Any:
        return self.call("fmi2GetFMUstate", self.slave.getFMUstate)

    def set_state(self, state: Any) -> None:
        self.call("fmi2SetFMUstate", self.slave.setFMUstate, state)


class Fmi3Adapter(_Adapter):
    """FMI 3.0: fmi3SetFloat64 / fmi3GetFloat64 / fmi3DoStep; each variable is its own
    port, arrays included; only Float64 inputs and outputs."""

    version = 3
    SET, GET, STEP = "fmi3SetFloat64", "fmi3GetFloat64", "fmi3DoStep"
    INSTANTIATE, RESET, TERMINATE = "fmi3InstantiateCoSimulation", "fmi3Reset", "fmi3Terminate"
    SLAVE = FMU3Slave

    def __init__(self, md: Any, source: str = "the FMU") -> None:
        super().__init__(md, source)
        self._param_arrays: dict[str, np.ndarray] = {}  # variable -> all its values

    def _instantiate(self, slave: Any) -> None:
        slave.instantiate(logMessage=self.log.fmi3_callback())

    def instantiate(self, unzipdir: str, instance_name: str, label: str | None = None
                    ) -> None:
        super().instantiate(unzipdir, instance_name, label)
        # fmi3DoStep's out-arguments, passed as the same pointers at every step.
        self._step_flags = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool())
        self._last_time = ctypes.c_double()
        self._step_out = (*(ctypes.pointer(f) for f in self._step_flags),
                          ctypes.pointer(self._last_time))

    def unsupported(self) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality in ("input", "output")
                and v.type != "Float64"]

    def call_name(self, vtype: str, get: bool) -> str:
        return self.GET if get else self.SET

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
        for x in values:
            _check_integer(block, key, v.type, x)
        current = self._param_arrays.get(v.name)
        if current is None:  # start from the start values: an element sets only itself
            current = _start_array(v, self.source)
            self._param_arrays[v.name] = current
        if element is None:
            current[:] = values
        else:
            current[element] = values[0]

    def initialize(self, t0: float) -> None:
        """Start time, parameters, initialisation mode (the FMI 3.0 call sequence)."""
        fmu, call = self.slave, self.call
        call("fmi3EnterInitializationMode", fmu.enterInitializationMode, startTime=t0,
             setup=True)
        for vname, values in self._param_arrays.items():
            v = self.by_name[vname]
            if v.type == "Float64":
                call(f"fmi3SetFloat64({vname}: Float64)", fmu.setFloat64, [v.valueReference],
                     values.tolist(), setup=True)
            elif v.type == "Int32":
                call(f"fmi3SetInt32({vname}: Int32)", fmu.setInt32, [v.valueReference],
                     [int(x) for x in values], setup=True)
            else:  # Enumeration: set as Int64
                call(f"fmi3SetInt64({vname}: Enumeration)", fmu.setInt64, [v.valueReference],
                     [int(x) for x in values], setup=True)
        call("fmi3ExitInitializationMode", fmu.exitInitializationMode, setup=True)

    def getter(self, vr: Any, nvr: int, buf: Any, nvalues: int) -> Callable[[], int]:
        """fmi3GetFloat64 of `nvr` variables (`nvalues` values) into `buf`."""
        return partial(self._get, self.component, vr, nvr, buf, nvalues)

    def setter(self, vr: Any, values: Any, width: int) -> Callable[[], int]:
        """fmi3SetFloat64 of the variables `vr` (`width` values) from `values`."""
        return partial(self._set, self.component, vr, len(vr), values, width)

    def do_step(self, t: float, h: float) -> int:
        return self._step(self.slave.component, t, h, True, *self._step_out)

    def get_state(self) -> Any:
        return self.call("fmi3GetFMUState", self.slave.getFMUState)

    def set_state(self, state: Any) -> None:
        self.call("fmi3SetFMUState", self.slave.setFMUState, state)


Adapter = Fmi2Adapter | Fmi3Adapter


def adapter(md: Any, source: str = "the FMU") -> Adapter:
    """The adapter of a co-simulation FMU's model description (of the file `source`), by
    its FMI version."""
    cls = Fmi3Adapter if md.fmiVersion.startswith("3.") else Fmi2Adapter
    return cls(md, source)


__all__ = ["Adapter", "FMUError", "Fmi2Adapter", "Fmi3Adapter", "INDEXED", "adapter", "size"]
