"""An FMI 2.0 or 3.0 co-simulation FMU as a diagram block (through fmpy's FMU2Slave or
FMU3Slave).

Ports come from modelDescription.xml: FMI 2.0 scalar variables named `base[i]` (1-based)
form a vector port `base`; an FMI 3.0 variable is one port (an array variable a vector
port of its size). An output's direct feedthrough comes from <ModelStructure>. The FMU
advances with its own internal solver in `update` (fmi2DoStep / fmi3DoStep over the
block's step). Hot path: raw ctypes calls on preallocated buffers, one fmi2GetReal /
fmi3GetFloat64 per schedule call. An FMI 3.0 instance binds its own variants of the hot
methods at construction, so the FMI 2.0 path tests no version per call.
"""

from __future__ import annotations

import ctypes
import difflib
import re
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from fmu.description import remembered

from .protocol import Port

_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")
_DESCRIPTIONS: dict[tuple[Any, ...], Any] = {}  # modelDescription.xml by file version


def _needed_to_run(name: str) -> bool:
    """The members of an FMU an instance needs here: its description, resources and this
    platform's binary (not sources/, documentation/ or the other platforms' binaries, which
    would make every run unpack megabytes it never reads)."""
    import fmpy

    if name.startswith("binaries/"):
        return name.startswith((f"binaries/{fmpy.platform}/",
                                f"binaries/{fmpy.platform_tuple}/"))
    return not name.startswith(("sources/", "documentation/"))


class FMUError(RuntimeError):
    """An FMI call failed; the message names the block, the call and the time."""


def _size(v: Any) -> int:
    """Number of elements of a variable (FMI 3.0 arrays; 1 for a scalar)."""
    return int(np.prod(v.shape)) if getattr(v, "shape", None) else 1


def _group(variables: Sequence[Any], fmi3: bool = False) -> dict[str, list[Any]]:
    """Group scalar variables into vector ports by their `name[i]` base, in index order
    (FMI 3.0: each variable is its own port, arrays included)."""
    if fmi3:
        return {v.name: [v] for v in variables}
    groups: dict[str, list[tuple[int, Any]]] = {}
    for v in variables:
        m = _INDEXED.match(v.name)
        base, idx = (m.group(1), int(m.group(2))) if m else (v.name, 1)
        groups.setdefault(base, []).append((idx, v))
    out: dict[str, list[Any]] = {}
    for base, items in groups.items():
        items.sort(key=lambda iv: iv[0])
        if [i for i, _ in items] != list(range(1, len(items) + 1)):
            raise ValueError(f"FMU variables {base}[...] are not indexed 1..{len(items)}")
        out[base] = [v for _, v in items]
    return out


class FMUBlock:
    """A co-simulation FMU in a diagram.

    `inputs`: the input ports to expose (default: all); the others keep their start
    values. `parameters`: name -> value; a vector value for a base name `x` sets
    `x[1]`, `x[2]`, ... Unknown names raise ValueError with the closest matches.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        name: str = "plant",
        inputs: Sequence[str] | None = None,
        parameters: Mapping[str, Any] | None = None,
        sample_time: float = 0.0,
    ) -> None:
        self.name = name
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"block {name!r}: FMU file {self.path} does not exist")
        # Parsed once per process and file version (fmu.remembered): shared, read-only.
        self.md = remembered(_DESCRIPTIONS, self.path, lambda p: read_model_description(str(p)))
        if self.md.coSimulation is None:
            raise ValueError(f"block {name!r}: {self.path.name} has no co-simulation interface")
        self.fmi3 = self.md.fmiVersion.startswith("3.")
        if self.fmi3:
            bad = [v.name for v in self.md.modelVariables if v.causality in ("input", "output")
                   and v.type != "Float64"]
            if bad:
                raise ValueError(f"block {name!r}: only Float64 inputs and outputs are "
                                 f"supported, not {', '.join(bad)}")
        self.sample_time = float(sample_time)
        self._by_name = {v.name: v for v in self.md.modelVariables}
        # Old names kept as local aliases of an input or output (f_tip of moment_tip and
        # force_tip, v_tip of omega_tip and velocity_tip) are ports too.
        primary = {(v.type, v.valueReference): v for v in self.md.modelVariables
                   if v.causality in ("input", "output")}
        alias_of = {id(v): primary[(v.type, v.valueReference)]
                    for v in self.md.modelVariables if v.causality == "local"
                    and (v.type, v.valueReference) in primary}

        def causality(v: Any) -> str:
            return alias_of[id(v)].causality if id(v) in alias_of else v.causality

        in_groups = _group([v for v in self.md.modelVariables if causality(v) == "input"],
                           self.fmi3)
        out_groups = _group([v for v in self.md.modelVariables if causality(v) == "output"],
                            self.fmi3)
        if isinstance(inputs, str):
            inputs = (inputs,)
        if inputs is not None:
            for p in inputs:
                if p not in in_groups:
                    raise ValueError(
                        f"block {name!r}: the FMU has no input {p!r} (inputs: "
                        f"{', '.join(in_groups)})"
                    )
            in_groups = {p: in_groups[p] for p in inputs}
        else:  # by default the old names (aliases) stand for the inputs they cover
            covered = {(v.type, v.valueReference) for vs in in_groups.values() for v in vs
                       if id(v) in alias_of}
            in_groups = {b: vs for b, vs in in_groups.items()
                         if any(id(v) in alias_of for v in vs)
                         or not all((v.type, v.valueReference) in covered for v in vs)}
        self._in_groups = in_groups
        input_of = {id(v): base for base, vs in in_groups.items() for v in vs}
        for base, vs in in_groups.items():  # a dependency on a primary reaches its aliases
            for v in vs:
                if id(v) in alias_of:
                    input_of.setdefault(("alias", id(alias_of[id(v)])), set()).add(base)
        feed: dict[str, set[str]] = {base: set() for base in out_groups}
        all_inputs = set(in_groups)
        unknown_of = {id(u.variable): u for u in self.md.outputs}
        for base, vs in out_groups.items():
            for v in vs:
                u = unknown_of.get(id(alias_of.get(id(v), v)))
                if u is None or u.dependencies is None:  # FMI: absent = depends on all
                    feed[base] |= all_inputs
                else:
                    feed[base] |= {input_of[id(d)] for d in u.dependencies if id(d) in input_of}
                    for d in u.dependencies:
                        feed[base] |= input_of.get(("alias", id(d)), set())
        # State-only outputs first so each schedule call reads one contiguous range.
        order = sorted(out_groups, key=lambda b: bool(feed[b]))
        width = {b: sum(_size(v) for v in vs) for b, vs in {**in_groups, **out_groups}.items()}
        self.input_ports = tuple(
            Port(b, width[b], unit=vs[0].unit or "", description=vs[0].description or "")
            for b, vs in in_groups.items()
        )
        self.output_ports = tuple(
            Port(b, width[b], tuple(sorted(feed[b])), out_groups[b][0].unit or "",
                 out_groups[b][0].description or "")
            for b in order
        )
        self._feed_ports = {b for b in order if feed[b]}
        self.parameters: dict[str, Any] = {}
        self._param_values: list[tuple[int, float]] = []
        self._param_arrays: dict[str, np.ndarray] = {}  # FMI 3.0: variable -> all its values
        for key, value in (parameters or {}).items():
            self._add_parameter(key, value)
        # Output buffer: all output ports back to back; ports are numpy views into it.
        out_vars = [v for b in order for v in out_groups[b]]
        n_out = sum(_size(v) for v in out_vars)
        self._out_vr = (ctypes.c_uint * len(out_vars))(*[v.valueReference for v in out_vars])
        self._out_buf = (ctypes.c_double * n_out)()
        flat = np.ctypeslib.as_array(self._out_buf)
        self._out: dict[str, np.ndarray] = {}
        self._range: dict[str, tuple[int, int]] = {}
        self._vr_range: dict[str, tuple[int, int]] = {}  # FMI 3.0: the ports' value references
        i = j = 0
        for b in order:
            w = width[b]
            self._out[b] = flat[i:i + w]
            self._range[b] = (i, i + w)
            self._vr_range[b] = (j, j + len(out_groups[b]))
            i += w
            j += len(out_groups[b])
        self._in_vr = {
            b: (ctypes.c_uint * len(vs))(*[v.valueReference for v in vs])
            for b, vs in in_groups.items()
        }
        self._in_width = {b: width[b] for b in in_groups}
        self._in_bound: dict[str, tuple[np.ndarray, Any]] = {}
        self._fmu: FMU2Slave | None = None
        self._unzipdir: str | None = None
        self._step = 0.0
        self._t = 0.0
        self._failed = False
        self._plans: dict[tuple[str, ...], tuple[bool, bool, int, Any, Any]] = {}
        self._depends = {p.name: set(p.depends_on) for p in self.output_ports}
        self._all_ports = tuple(p.name for p in self.output_ports)
        self._inputs_at: float | None = None
        if self.fmi3:  # the FMI 3.0 variants of the hot methods (module docstring)
            self._set_inputs = self._set_inputs3
            self.update = self._update3

    def _add_parameter(self, key: str, value: Any) -> None:
        if self.fmi3:
            self._add_parameter3(key, value)
            return
        values = np.atleast_1d(np.asarray(value, dtype=float))
        if key in self._by_name:
            names = [key]
        elif f"{key}[1]" in self._by_name:  # a vector: key[1], key[2], ...
            names = []
            while f"{key}[{len(names) + 1}]" in self._by_name:
                names.append(f"{key}[{len(names) + 1}]")
        else:
            bases = {_INDEXED.sub(r"\1", n) for n in self._by_name}  # q0[1] -> q0
            close = difflib.get_close_matches(key, sorted(bases | set(self._by_name)), n=4)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ValueError(f"block {self.name!r}: the FMU has no parameter {key!r}{hint}")
        for n in names:
            v = self._by_name[n]
            if v.causality not in ("parameter", "input"):
                raise ValueError(f"block {self.name!r}: {n!r} is not a parameter "
                                 f"(causality {v.causality})")
        if len(names) != values.size:
            raise ValueError(f"block {self.name!r}: parameter {key!r} takes {len(names)} "
                             f"values, got {values.size}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"block {self.name!r}: parameter {key!r} is not finite: "
                             f"{values.tolist()}")
        self.parameters[key] = value
        self._param_values.extend(
            (self._by_name[n].valueReference, float(x)) for n, x in zip(names, values, strict=True)
        )

    def _add_parameter3(self, key: str, value: Any) -> None:
        """FMI 3.0: `key` names a variable (an array takes all its values) or one element
        `array[i]` (1-based; the FMI 2.0 scalar name)."""
        values = np.atleast_1d(np.asarray(value, dtype=float))
        element = None
        if key in self._by_name:
            v = self._by_name[key]
        elif (m := _INDEXED.match(key)) and m.group(1) in self._by_name and \
                self._by_name[m.group(1)].shape:
            v = self._by_name[m.group(1)]
            element = int(m.group(2)) - 1
            if not 0 <= element < _size(v):
                raise ValueError(f"block {self.name!r}: {key!r}: index out of 1..{_size(v)}")
        else:
            close = difflib.get_close_matches(key, sorted(self._by_name), n=4)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ValueError(f"block {self.name!r}: the FMU has no parameter {key!r}{hint}")
        if v.causality not in ("parameter", "input"):
            raise ValueError(f"block {self.name!r}: {v.name!r} is not a parameter "
                             f"(causality {v.causality})")
        if v.type not in ("Float64", "Int32", "Enumeration"):
            raise ValueError(f"block {self.name!r}: parameter {v.name!r} has type {v.type}, "
                             "not a number")
        want = 1 if element is not None else _size(v)
        if values.size != want:
            raise ValueError(f"block {self.name!r}: parameter {key!r} takes {want} values, "
                             f"got {values.size}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"block {self.name!r}: parameter {key!r} is not finite: "
                             f"{values.tolist()}")
        if v.type != "Float64" and not np.all(values == np.round(values)):
            raise ValueError(f"block {self.name!r}: parameter {key!r} is an integer "
                             f"({v.type}), got {values.tolist()}")
        current = self._param_arrays.get(v.name)
        if current is None:  # start from the start values: an element sets only itself
            start = v.start if v.start is not None else [0.0] * _size(v)
            start = start.split() if isinstance(start, str) else np.atleast_1d(start)
            current = np.asarray([float(x) for x in start], dtype=float)
            self._param_arrays[v.name] = current
        if element is None:
            current[:] = values
        else:
            current[element] = values[0]
        self.parameters[key] = value

    def _set_parameters3(self) -> None:
        fmu = self._fmu
        for vname, values in self._param_arrays.items():
            v = self._by_name[vname]
            if v.type == "Float64":
                fmu.setFloat64([v.valueReference], values.tolist())
            elif v.type == "Int32":
                fmu.setInt32([v.valueReference], [int(x) for x in values])
            else:  # Enumeration: set as Int64
                fmu.setInt64([v.valueReference], [int(x) for x in values])

    # ------------------------------------------------------------------ lifecycle
    def bind_step(self, step: float) -> None:
        """Called by the master: the communication step of this block."""
        self._step = float(step)

    def _check(self, status: int, call: str) -> None:
        if status > 1:  # fmi2Warning
            self._failed = True
            raise FMUError(f"block {self.name!r}: {call} failed with status {status} "
                           f"at t = {self._t:.6g} s")

    def reset(self, t0: float) -> None:
        self._t = float(t0)
        self._failed = False
        if self._fmu is None:
            self._instantiate()
        else:
            self._fmu.reset()
        try:
            self._initialize(float(t0))
        except Exception as exc:  # fmpy raises on fmi2Error/fmi3Error; the FMU logged why
            self._failed = True
            raise FMUError(f"block {self.name!r}: initialisation failed ({exc}); the FMU's "
                           "log above names the variable") from exc
        self._in_bound.clear()
        self._inputs_at = None

    def _instantiate(self) -> None:
        """Unpack the FMU and instantiate it; keep its raw ctypes entry points (no per-call
        Python layer on the hot path)."""
        self._unzipdir = extract(str(self.path), include=_needed_to_run)
        slave = FMU3Slave if self.fmi3 else FMU2Slave
        self._fmu = slave(guid=self.md.guid, unzipDirectory=self._unzipdir,
                          modelIdentifier=self.md.coSimulation.modelIdentifier,
                          instanceName=self.name)
        self._fmu.instantiate()
        fns = self._fmu._functions
        if self.fmi3:
            self._c_get = fns["fmi3GetFloat64"]
            self._c_set = fns["fmi3SetFloat64"]
            self._c_step = fns["fmi3DoStep"]
            # fmi3DoStep's out-arguments, passed as the same pointers at every step.
            self._step_flags = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool())
            self._last_time = ctypes.c_double()
            self._step_out = (*(ctypes.pointer(f) for f in self._step_flags),
                              ctypes.pointer(self._last_time))
        else:
            self._c_get = fns["fmi2GetReal"]
            self._c_set = fns["fmi2SetReal"]
            self._c_step = fns["fmi2DoStep"]

    def _initialize(self, t0: float) -> None:
        """Start time, parameters, initialisation mode (FMI 2.0 or 3.0 call sequence)."""
        fmu = self._fmu
        if self.fmi3:
            fmu.enterInitializationMode(startTime=t0)
            self._set_parameters3()
        else:
            fmu.setupExperiment(startTime=t0)
            fmu.enterInitializationMode()
            if self._param_values:
                vrs, vals = zip(*self._param_values, strict=True)
                fmu.setReal(list(vrs), list(vals))
        fmu.exitInitializationMode()

    def close(self) -> None:
        if self._fmu is not None:
            try:
                if not self._failed:  # FMI 2.0/3.0: no terminate after an error
                    self._fmu.terminate()
            finally:
                self._fmu.freeInstance()
                self._fmu = None
        if self._unzipdir:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass

    # ------------------------------------------------------------------ stepping
    def _set_inputs(self, inputs: Mapping[str, np.ndarray]) -> None:
        comp = self._fmu.component
        bound = self._in_bound
        for b, vr in self._in_vr.items():
            arr = inputs[b]
            entry = bound.get(b)
            if entry is None or entry[0] is not arr:
                if arr.dtype != np.float64 or not arr.flags.c_contiguous:
                    raise ValueError(f"block {self.name!r}: input {b!r} must be a contiguous "
                                     "float64 array")
                entry = (arr, arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
                bound[b] = entry
            if self._c_set(comp, vr, len(vr), entry[1]) > 1:
                self._check(2, f"fmi2SetReal({b})")

    def _set_inputs3(self, inputs: Mapping[str, np.ndarray]) -> None:
        comp = self._fmu.component
        bound = self._in_bound
        width = self._in_width
        for b, vr in self._in_vr.items():
            arr = inputs[b]
            entry = bound.get(b)
            if entry is None or entry[0] is not arr:
                if arr.dtype != np.float64 or not arr.flags.c_contiguous:
                    raise ValueError(f"block {self.name!r}: input {b!r} must be a contiguous "
                                     "float64 array")
                entry = (arr, arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
                bound[b] = entry
            if self._c_set(comp, vr, len(vr), entry[1], width[b]) > 1:
                self._check(2, f"fmi3SetFloat64({b})")

    def _plan(self, ports: Sequence[str]) -> tuple[bool, bool, int, Any, Any]:
        """(sets inputs?, all inputs current?, count, vr pointer, buffer pointer) of one
        schedule call; FMI 3.0: count is (number of value references, number of values)."""
        plan = self._plans.get(tuple(ports))
        if plan is None:
            sets, current, vr_at, nvr, lo, n = self.native_call(ports)
            vr = ctypes.cast(ctypes.byref(self._out_vr, 4 * vr_at),
                             ctypes.POINTER(ctypes.c_uint))
            buf = ctypes.cast(ctypes.byref(self._out_buf, 8 * lo),
                              ctypes.POINTER(ctypes.c_double))
            count: Any = (nvr, n) if self.fmi3 else n
            plan = (sets, current, count, vr, buf)
            self._plans[tuple(ports)] = plan
        return plan

    def native_call(self, ports: Sequence[str]) -> tuple[bool, bool, int, int, int, int]:
        """One schedule call's plan as offsets: (sets inputs?, all inputs current?, first
        value reference index, number of value references, first buffer index, number of
        values). One contiguous range of the output buffer, the ports in between included
        (the native engine, cosim/engine.py, makes the same calls from C++)."""
        lo = min(self._range[p][0] for p in ports)
        hi = max(self._range[p][1] for p in ports)
        vlo = min(self._vr_range[p][0] for p in ports)
        vhi = max(self._vr_range[p][1] for p in ports)
        deps = set().union(*(self._depends[p] for p in ports))
        # The inputs count as sent for this instant only if these ports depend on all
        # of them: the others' drivers may still run later in the same instant.
        if self.fmi3:
            return bool(deps), deps >= set(self._in_vr), vlo, vhi - vlo, lo, hi - lo
        return bool(deps), deps >= set(self._in_vr), lo, hi - lo, lo, hi - lo

    def native_plan(self) -> dict[str, Any]:
        """What the native engine needs to call this instance's FMI C API itself, as this
        block does (after reset): the FMI version, the instance and the raw entry points
        (fmi2SetReal/fmi2GetReal/fmi2DoStep or fmi3SetFloat64/fmi3GetFloat64/fmi3DoStep)
        as addresses, the communication step, the input ports' value references and
        widths (in input_ports order), the output value references, the output buffer's
        address and the ports' numpy views of it. Read-only: nothing here changes."""
        if self._fmu is None:
            raise RuntimeError(f"block {self.name!r}: reset() before native_plan()")

        def address(fn: Any) -> int:
            return int(ctypes.cast(fn, ctypes.c_void_p).value or 0)

        return {
            "fmi": 3 if self.fmi3 else 2,
            "component": int(self._fmu.component or 0),
            "set": address(self._c_set), "get": address(self._c_get),
            "step": address(self._c_step), "step_size": self._step,
            "in_vr": [list(self._in_vr[p.name]) for p in self.input_ports],
            "in_width": [self._in_width[p.name] for p in self.input_ports],
            "out_vr": list(self._out_vr),
            "out_buf": ctypes.addressof(self._out_buf),
            "outputs": dict(self._out),
        }

    def partial_outputs(self, t: float, inputs: Mapping[str, np.ndarray],
                        ports: Sequence[str]) -> Mapping[str, np.ndarray]:
        """Settle only `ports` (the master's per-port schedule)."""
        self._t = t
        sets, current, count, vr, buf = self._plan(ports)
        if sets:
            self._set_inputs(inputs)
            if current:
                self._inputs_at = t
        if self.fmi3:
            if self._c_get(self._fmu.component, vr, count[0], buf, count[1]) > 1:
                self._check(2, "fmi3GetFloat64")
        elif self._c_get(self._fmu.component, vr, count, buf) > 1:
            self._check(2, "fmi2GetReal")
        return self._out

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        return self.partial_outputs(t, inputs, self._all_ports)

    def evaluator(self, ports: Sequence[str]) -> Any:
        """partial_outputs(t, inputs, ports) as a callable(t, inputs) with the ports'
        buffer range resolved once (the master's hot path)."""
        if self._fmu is None:
            raise RuntimeError(f"block {self.name!r}: reset() before evaluator()")
        sets, current, count, vr, buf = self._plan(ports)
        get, out, fmu = self._c_get, self._out, self._fmu
        comp = fmu.component
        if self.fmi3:
            nvr, nvalues = count

            def evaluate3(t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
                self._t = t
                if sets:
                    self._set_inputs(inputs)
                    if current:
                        self._inputs_at = t
                if get(comp, vr, nvr, buf, nvalues) > 1:
                    self._check(2, "fmi3GetFloat64")
                return out

            return evaluate3

        def evaluate(t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
            self._t = t
            if sets:
                self._set_inputs(inputs)
                if current:
                    self._inputs_at = t
            if get(comp, vr, count, buf) > 1:
                self._check(2, "fmi2GetReal")
            return out

        return evaluate

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        self._t = t
        if self._inputs_at != t:  # not yet sent at this instant by a feedthrough read
            self._set_inputs(inputs)
        self._inputs_at = None
        if self._c_step(self._fmu.component, t, self._step, 1) > 1:
            self._check(2, "fmi2DoStep")

    def _update3(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        self._t = t
        if self._inputs_at != t:  # not yet sent at this instant by a feedthrough read
            self._set_inputs(inputs)
        self._inputs_at = None
        if self._c_step(self._fmu.component, t, self._step, True, *self._step_out) > 1:
            self._check(2, "fmi3DoStep")

    # ------------------------------------------------------------------ state
    def get_state(self) -> Any:
        return self._fmu.getFMUState() if self.fmi3 else self._fmu.getFMUstate()

    def set_state(self, state: Any) -> None:
        if self.fmi3:
            self._fmu.setFMUState(state)
        else:
            self._fmu.setFMUstate(state)
