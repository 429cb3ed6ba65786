"""An FMI 2.0 or 3.0 co-simulation FMU as a diagram block.

Ports come from modelDescription.xml: FMI 2.0 scalar variables named `base[i]` (1-based)
form a vector port `base`; an FMI 3.0 variable is one port (an array variable a vector
port of its size). An output's direct feedthrough comes from <ModelStructure>. The FMU
advances with its own internal solver in `update` (fmi2DoStep / fmi3DoStep over the
block's step). Everything that differs between the two versions is in the block's adapter
(cosim/core/fmi.py), so this block is written once. Hot path: raw ctypes calls on
preallocated buffers, one fmi2GetReal / fmi3GetFloat64 per schedule call.
"""

from __future__ import annotations

import ctypes
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import extract

from fmu.check import read_description
from fmu.description import remembered, unit_of

from .fmi import INDEXED, Adapter, FMUError, adapter, size
from .protocol import Port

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


def _left_out(v: Any, unconnected: set[str]) -> bool:
    """Whether the user left variable `v` out of the ports (by its name or its port's)."""
    return v.name in unconnected or INDEXED.sub(r"\1", v.name) in unconnected


def _check_types(groups: dict[str, list[Any]], fmi: Adapter, name: str, kind: str) -> None:
    """One line for a port the block cannot exchange: a String variable, or a vector port
    whose elements have different types."""
    for base, vs in groups.items():
        for v in vs:
            if v.type == "String":
                raise ValueError(
                    f"block {name!r}: {kind} {v.name!r} is an FMI {fmi.version}.0 String, "
                    f"which cannot be a port (leave it out: unconnected=({v.name!r},))")
        types = sorted({v.type for v in vs})
        if len(types) > 1:
            raise ValueError(f"block {name!r}: {kind} port {base!r} mixes the FMI types "
                             f"{', '.join(types)} in its elements {base}[1..{len(vs)}]")


def _port_groups(md: Any, fmi: Adapter, inputs: Sequence[str] | None, name: str,
                 unconnected: set[str] = frozenset()  # type: ignore[assignment]
                 ) -> tuple[dict[str, list[Any]], dict[str, list[Any]], dict[str, set[str]]]:
    """(input groups, output groups, feedthrough): the variables of each exposed input and
    each output port, and the inputs each output depends on directly. Old names kept as
    local aliases of an input or output (f_tip of moment_tip and force_tip, v_tip of
    omega_tip and velocity_tip) are ports too. Variables named in `unconnected` are no
    ports (an input keeps its start value)."""
    primary = {(v.type, v.valueReference): v for v in md.modelVariables
               if v.causality in ("input", "output")}
    alias_of = {id(v): primary[(v.type, v.valueReference)]
                for v in md.modelVariables if v.causality == "local"
                and (v.type, v.valueReference) in primary}

    def causality(v: Any) -> str:
        return alias_of[id(v)].causality if id(v) in alias_of else v.causality

    in_groups = fmi.group([v for v in md.modelVariables if causality(v) == "input"
                           and not _left_out(v, unconnected)])
    out_groups = fmi.group([v for v in md.modelVariables if causality(v) == "output"
                            and not _left_out(v, unconnected)])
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
    input_of: dict[Any, Any] = {id(v): base for base, vs in in_groups.items() for v in vs}
    for base, vs in in_groups.items():  # a dependency on a primary reaches its aliases
        for v in vs:
            if id(v) in alias_of:
                input_of.setdefault(("alias", id(alias_of[id(v)])), set()).add(base)
    feed: dict[str, set[str]] = {base: set() for base in out_groups}
    all_inputs = set(in_groups)
    unknown_of = {id(u.variable): u for u in md.outputs}
    for base, vs in out_groups.items():
        for v in vs:
            u = unknown_of.get(id(alias_of.get(id(v), v)))
            if u is None or u.dependencies is None:  # FMI: absent = depends on all
                feed[base] |= all_inputs
            else:
                feed[base] |= {input_of[id(d)] for d in u.dependencies if id(d) in input_of}
                for d in u.dependencies:
                    feed[base] |= input_of.get(("alias", id(d)), set())
    _check_types(in_groups, fmi, name, "input")
    _check_types(out_groups, fmi, name, "output")
    return in_groups, out_groups, feed


class FMUBlock:
    """A co-simulation FMU in a diagram.

    `inputs`: the input ports to expose (default: all); the others keep their start
    values. `unconnected`: input or output variables (or ports) that are no ports, e.g.
    String variables, which cannot be. FMI 2.0 Integer and Enumeration ports are int32,
    Boolean ports bool, Real ports float64 (`Port.dtype`). `parameters`: name -> value;
    a vector value for a base name `x` sets `x[1]`, `x[2]`, ... Unknown names raise
    ValueError with the closest matches.
    `fmi` is the instance's adapter (its `version`, 2 or 3).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        name: str = "plant",
        inputs: Sequence[str] | None = None,
        parameters: Mapping[str, Any] | None = None,
        sample_time: float = 0.0,
        unconnected: Sequence[str] = (),
    ) -> None:
        self.name = name
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"block {name!r}: FMU file {self.path} does not exist")
        # Parsed once per process and file version (fmu.remembered): shared, read-only.
        # A malformed or invalid description: one ValueError line naming the variable.
        self.md = remembered(_DESCRIPTIONS, self.path, read_description)
        if self.md.coSimulation is None:
            raise ValueError(f"block {name!r}: {self.path.name} has no co-simulation interface")
        self.fmi = adapter(self.md, str(self.path))
        bad = self.fmi.unsupported()
        if bad:
            raise ValueError(f"block {name!r}: only Float64 inputs and outputs are "
                             f"supported, not {', '.join(bad)}")
        self.sample_time = float(sample_time)
        if isinstance(unconnected, str):
            unconnected = (unconnected,)
        in_groups, out_groups, feed = _port_groups(self.md, self.fmi, inputs, name,
                                                   set(unconnected))
        self._in_groups = in_groups
        self._vtype = {b: vs[0].type for b, vs in {**in_groups, **out_groups}.items()}
        self._dtype = {b: self.fmi.dtype(vs[0])
                       for b, vs in {**in_groups, **out_groups}.items()}
        self._label = {b: vs[0].name if len(vs) == 1 else f"{b}[1..{len(vs)}]"
                       for b, vs in {**in_groups, **out_groups}.items()}
        # State-only outputs first so each schedule call reads one contiguous range.
        order = sorted(out_groups, key=lambda b: bool(feed[b]))
        width = {b: sum(size(v) for v in vs) for b, vs in {**in_groups, **out_groups}.items()}
        self.input_ports = tuple(
            Port(b, width[b], unit=unit_of(vs[0]) or "", description=vs[0].description or "",
                 dtype=self._dtype[b])
            for b, vs in in_groups.items()
        )
        self.output_ports = tuple(
            Port(b, width[b], tuple(sorted(feed[b])), unit_of(out_groups[b][0]) or "",
                 out_groups[b][0].description or "", self._dtype[b])
            for b in order
        )
        self._feed_ports = {b for b in order if feed[b]}
        self.parameters: dict[str, Any] = {}
        for key, value in (parameters or {}).items():
            self._add_parameter(key, value)
        self._output_buffer([(b, out_groups[b], width[b]) for b in order
                             if self._dtype[b] == np.float64])
        self._typed_buffers([(b, out_groups[b]) for b in order
                             if self._dtype[b] != np.float64])
        self._in_vr = {
            b: (ctypes.c_uint * len(vs))(*[v.valueReference for v in vs])
            for b, vs in in_groups.items()
        }
        self._in_width = {b: width[b] for b in in_groups}
        self._in_bound: dict[str, tuple[np.ndarray, Any]] = {}
        self._unzipdir: str | None = None
        self._step = 0.0
        self._t = 0.0
        self._failed = False
        self._plans: dict[tuple[str, ...], tuple[bool, bool, Any]] = {}
        self._depends = {p.name: set(p.depends_on) for p in self.output_ports}
        self._all_ports = tuple(p.name for p in self.output_ports)
        self._inputs_at: float | None = None
        # The mapping those inputs were read from: a step on another mapping (the Jacobi
        # master steps on new inputs after reading the outputs on the held ones) sends its
        # own, even at the same instant.
        self._inputs_from: Any = None

    @property
    def fmi3(self) -> bool:
        """Whether the FMU is an FMI 3.0 one."""
        return self.fmi.version == 3

    def _output_buffer(self, ports: list[tuple[str, list[Any], int]]) -> None:
        """All output ports back to back in one ctypes buffer, each port a numpy view of
        its range; the value references in the same order."""
        out_vars = [v for _, vs, _ in ports for v in vs]
        n_out = sum(size(v) for v in out_vars)
        self._out_vr = (ctypes.c_uint * len(out_vars))(*[v.valueReference for v in out_vars])
        self._out_buf = (ctypes.c_double * n_out)()
        flat = np.ctypeslib.as_array(self._out_buf)
        self._out: dict[str, np.ndarray] = {}
        self._range: dict[str, tuple[int, int]] = {}  # the ports' values in the buffer
        self._vr_range: dict[str, tuple[int, int]] = {}  # ... and their value references
        i = j = 0
        for b, vs, w in ports:
            self._out[b] = flat[i:i + w]
            self._range[b] = (i, i + w)
            self._vr_range[b] = (j, j + len(vs))
            i += w
            j += len(vs)

    def _typed_buffers(self, ports: list[tuple[str, list[Any]]]) -> None:
        """Each Integer or Boolean output port its own C int buffer, read by its own call
        (fmi2GetInteger / fmi2GetBoolean): an Integer port is a numpy view of the buffer,
        a Boolean port a bool array converted from it after each read."""
        self._typed: dict[str, tuple[Any, Any, np.ndarray, np.ndarray]] = {}
        for b, vs in ports:
            vr = (ctypes.c_uint * len(vs))(*[v.valueReference for v in vs])
            buf = (ctypes.c_int * len(vs))()
            raw = np.ctypeslib.as_array(buf)
            out = raw if self._dtype[b] == np.int32 else np.zeros(len(vs), dtype=bool)
            self._typed[b] = (vr, buf, raw, out)
            self._out[b] = out

    def _typed_get(self, port: str) -> Any:
        vr, buf, raw, out = self._typed[port]
        get = self.fmi.getter_of(self._vtype[port], vr, buf)
        if out is raw:
            return get

        def get_bool() -> int:
            status = get()
            np.not_equal(raw, 0, out=out)
            return status

        return get_bool

    def _call_label(self, ports: Sequence[str], get: bool) -> str:
        """The failing call as the error names it: `fmi2GetInteger(count: Integer)`.
        Real ports keep the native engine's names (fmi2GetReal, fmi2SetReal(port)), so
        both engines fail with one message."""
        vtype = self._vtype[ports[0]]
        call = self.fmi.call_name(vtype, get)
        if self._dtype[ports[0]] == np.float64:
            return call if get else f"{call}({ports[0]})"
        return f"{call}({', '.join(self._label[p] for p in ports)}: {vtype})"

    def _add_parameter(self, key: str, value: Any) -> None:
        self.fmi.add_parameter(self.name, key, value)
        self.parameters[key] = value

    # ------------------------------------------------------------------ lifecycle
    def bind_step(self, step: float) -> None:
        """Called by the master: the communication step of this block."""
        self._step = float(step)

    def _check(self, status: int, call: str) -> None:
        if status > 1:  # fmi2Warning
            self._failed = True
            raise self.fmi.failure(call, status, self._t)

    def reset(self, t0: float) -> None:
        self._t = float(t0)
        self._failed = False
        try:
            if not self.fmi.instantiated:
                self._instantiate()
            else:
                self.fmi.reset()
            self.fmi.initialize(float(t0))
        except FMUError:  # the FMU's own reason, one line; no further call but free
            self._failed = True
            raise
        self._in_bound.clear()
        self._inputs_at = self._inputs_from = None

    def _instantiate(self) -> None:
        """Unpack the FMU and instantiate it (a new instance: no call prepared for an
        earlier one stands)."""
        self._unzipdir = extract(str(self.path), include=_needed_to_run)
        self._plans.clear()
        self.fmi.instantiate(self._unzipdir, self.name, str(self.path))

    def close(self) -> None:
        if self.fmi.instantiated:
            try:
                if not self._failed:  # FMI 2.0/3.0: no terminate after an error
                    self.fmi.terminate()
            finally:
                self.fmi.free()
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
        bound = self._in_bound
        for b in self._in_vr:
            arr = inputs[b]
            entry = bound.get(b)
            if entry is None or entry[0] is not arr:
                entry = (arr, self._bind_input(b, arr))
                bound[b] = entry
            if entry[1]() > 1:
                self._check(2, self._call_label([b], get=False))

    def _bind_input(self, b: str, arr: np.ndarray) -> Any:
        """The prepared set call of input port `b` from the array `arr` (of the port's
        dtype): fmi2SetReal / fmi2SetInteger straight from it, fmi2SetBoolean through a C
        int copy."""
        want = self._dtype[b]
        if arr.dtype != want or not arr.flags.c_contiguous:
            raise ValueError(f"block {self.name!r}: input {b!r} must be a contiguous "
                             f"{want} array, got {arr.dtype}")
        vr = self._in_vr[b]
        if want == np.float64:
            values = arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            return self.fmi.setter(vr, values, self._in_width[b])
        if want == np.int32:
            return self.fmi.setter_of(self._vtype[b], vr,
                                      arr.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
        ints = (ctypes.c_int * len(vr))()
        view = np.ctypeslib.as_array(ints)
        set_ = self.fmi.setter_of(self._vtype[b], vr, ints)

        def set_bool() -> int:
            np.copyto(view, arr, casting="unsafe")
            return set_()

        return set_bool

    def _plan(self, ports: Sequence[str]) -> tuple[bool, bool, Any]:
        """(sets inputs?, all inputs current?, the prepared get calls with the names their
        errors give) of one schedule call: one get of the float ports' range, one of each
        Integer or Boolean port."""
        plan = self._plans.get(tuple(ports))
        if plan is None:
            sets, current, vr_at, nvr, lo, n = self.native_call(ports)
            gets = []
            if nvr:
                vr = ctypes.cast(ctypes.byref(self._out_vr, 4 * vr_at),
                                 ctypes.POINTER(ctypes.c_uint))
                buf = ctypes.cast(ctypes.byref(self._out_buf, 8 * lo),
                                  ctypes.POINTER(ctypes.c_double))
                gets.append((self.fmi.getter(vr, nvr, buf, n), self.fmi.GET))
            gets += [(self._typed_get(p), self._call_label([p], get=True))
                     for p in ports if p in self._typed]
            plan = (sets, current, tuple(gets))
            self._plans[tuple(ports)] = plan
        return plan

    def native_call(self, ports: Sequence[str]) -> tuple[bool, bool, int, int, int, int]:
        """One schedule call's plan as offsets: (sets inputs?, all inputs current?, first
        value reference index, number of value references, first buffer index, number of
        values). One contiguous range of the output buffer, the ports in between included
        (the native engine, cosim/core/native_engine.py, makes the same calls from C++)."""
        real = [p for p in ports if p in self._range]  # the float64 ports
        lo = min((self._range[p][0] for p in real), default=0)
        hi = max((self._range[p][1] for p in real), default=0)
        vlo = min((self._vr_range[p][0] for p in real), default=0)
        vhi = max((self._vr_range[p][1] for p in real), default=0)
        deps = set().union(*(self._depends[p] for p in ports))
        # The inputs count as sent for this instant only if these ports depend on all
        # of them: the others' drivers may still run later in the same instant.
        return bool(deps), deps >= set(self._in_vr), vlo, vhi - vlo, lo, hi - lo

    def native_plan(self) -> dict[str, Any]:
        """What the native engine needs to call this instance's FMI C API itself, as this
        block does (after reset): the FMI version, the instance and the raw entry points
        (fmi2SetReal/fmi2GetReal/fmi2DoStep or fmi3SetFloat64/fmi3GetFloat64/fmi3DoStep)
        as addresses, the communication step, the input ports' value references and
        widths (in input_ports order), the output value references, the output buffer's
        address and the ports' numpy views of it. Read-only: nothing here changes."""
        if not self.fmi.instantiated:
            raise RuntimeError(f"block {self.name!r}: reset() before native_plan()")
        set_, get, step = self.fmi.entry_points()
        return {
            "fmi": self.fmi.version,
            "component": int(self.fmi.component or 0),
            "set": set_, "get": get, "step": step, "step_size": self._step,
            "in_vr": [list(self._in_vr[p.name]) for p in self.input_ports],
            "in_width": [self._in_width[p.name] for p in self.input_ports],
            "out_vr": list(self._out_vr),
            "out_buf": ctypes.addressof(self._out_buf),
            "outputs": dict(self._out),
        }

    def native_ran(self, t: float, inputs_at: float | None, failed: bool) -> None:
        """After the native engine stepped this instance: the block's own record of it
        (the last instant, the instant its inputs were last sent, whether a call
        failed), as its own calls would have left it."""
        self._t, self._inputs_at = t, inputs_at
        self._failed = self._failed or failed

    def partial_outputs(self, t: float, inputs: Mapping[str, np.ndarray],
                        ports: Sequence[str]) -> Mapping[str, np.ndarray]:
        """Settle only `ports` (the master's per-port schedule)."""
        self._t = t
        sets, current, gets = self._plan(ports)
        if sets:
            self._set_inputs(inputs)
            if current:
                self._inputs_at, self._inputs_from = t, inputs
        for get, call in gets:
            if get() > 1:
                self._check(2, call)
        return self._out

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        return self.partial_outputs(t, inputs, self._all_ports)

    def evaluator(self, ports: Sequence[str]) -> Any:
        """partial_outputs(t, inputs, ports) as a callable(t, inputs) with the ports'
        buffer range resolved once (the master's hot path)."""
        if not self.fmi.instantiated:
            raise RuntimeError(f"block {self.name!r}: reset() before evaluator()")
        sets, current, gets = self._plan(ports)
        out = self._out
        if len(gets) == 1:  # one get (float ports only): the loop below costs 5 % here
            (get, call), = gets

            def evaluate_one(t: float, inputs: Mapping[str, np.ndarray]
                             ) -> Mapping[str, np.ndarray]:
                self._t = t
                if sets:
                    self._set_inputs(inputs)
                    if current:
                        self._inputs_at, self._inputs_from = t, inputs
                if get() > 1:
                    self._check(2, call)
                return out

            return evaluate_one

        def evaluate(t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
            self._t = t
            if sets:
                self._set_inputs(inputs)
                if current:
                    self._inputs_at, self._inputs_from = t, inputs
            for get, call in gets:
                if get() > 1:
                    self._check(2, call)
            return out

        return evaluate

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        self._t = t
        # Not yet sent at this instant by a feedthrough read of these inputs.
        if self._inputs_at != t or self._inputs_from is not inputs:
            self._set_inputs(inputs)
        self._inputs_at = None
        if self.fmi.do_step(t, self._step) > 1:
            self._check(2, self.fmi.STEP)

    # ------------------------------------------------------------------ state
    def get_state(self) -> Any:
        return self.fmi.get_state()

    def set_state(self, state: Any) -> None:
        self.fmi.set_state(state)
