"""A block whose kernel is native code the user wrote (docs/native-kernels.md).

`NativeBlock(name, library, inputs=..., outputs=...)` loads `library` (a shared library
built against soacosim_kernel.h) with dlopen and creates its kernel through the C ABI entry
point `symbol` from the real parameters `params`. Under the native engine the kernel runs
with no Python per step (`cosim.native_kernels.kernel_for` returns it); under the Python
master this block calls the same kernel through `Kernel.outputs` / `Kernel.update`, so both
engines run the same code.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from .protocol import Port

__all__ = ["NativeBlock"]

PortSpec = Port | tuple[str, int] | tuple[str, int, Sequence[str]]


def _ports(spec: Iterable[PortSpec] | Mapping[str, int], what: str, name: str,
           default_deps: tuple[str, ...]) -> tuple[Port, ...]:
    items = list(spec.items()) if isinstance(spec, Mapping) else list(spec)
    ports: list[Port] = []
    for item in items:
        if isinstance(item, Port):
            port = item
        elif isinstance(item, tuple) and len(item) in (2, 3):
            deps = tuple(item[2]) if len(item) == 3 else default_deps
            port = Port(str(item[0]), int(item[1]), deps)
        else:
            raise ValueError(f"block {name!r}: {what} entries are Port, (name, width) or "
                             f"(name, width, depends_on), got {item!r}")
        if not port.name or port.width < 1:
            raise ValueError(f"block {name!r}: {what} port {port.name!r} needs a name and a "
                             f"width >= 1, got width {port.width}")
        ports.append(port)
    names = [p.name for p in ports]
    dup = {x for x in names if names.count(x) > 1}
    if dup:
        raise ValueError(f"block {name!r}: {what} port names repeat: {sorted(dup)}")
    return tuple(ports)


class NativeBlock:
    """A user's native kernel as a block.

    inputs / outputs: the ports in the kernel's order, each a `Port`, a (name, width) pair or
    a (name, width, depends_on) triple, or a {name: width} mapping. An output given without
    depends_on reads every input at the same instant (direct feedthrough); give
    depends_on=() for an output of the state alone (a delay, a filter's state). params: the
    real parameters passed to the kernel's create function. sample_time: seconds between
    updates (0: every base step).
    """

    def __init__(self, name: str, library: str | Path, *,
                 inputs: Iterable[PortSpec] | Mapping[str, int],
                 outputs: Iterable[PortSpec] | Mapping[str, int],
                 params: Sequence[float] = (), sample_time: float = 0.0,
                 symbol: str = "soacosim_kernel_create") -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"block name must be a non-empty string, got {name!r}")
        st = float(sample_time)
        if not (math.isfinite(st) and st >= 0.0):
            raise ValueError(f"block {name!r}: sample_time must be finite and >= 0, got "
                             f"{sample_time}")
        self.name = name
        self.input_ports = _ports(inputs, "inputs", name, ())
        all_in = tuple(p.name for p in self.input_ports)
        self.output_ports = _ports(outputs, "outputs", name, all_in)
        if not self.output_ports:
            raise ValueError(f"block {name!r}: a block needs at least one output port")
        if len(self.output_ports) > 64:
            raise ValueError(f"block {name!r}: at most 64 output ports (the ports bit mask)")
        for p in self.output_ports:
            unknown = [d for d in p.depends_on if d not in all_in]
            if unknown:
                raise ValueError(f"block {name!r}: output {p.name!r} depends on unknown "
                                 f"inputs {unknown}")
        self.sample_time = st
        values = np.asarray(params, dtype=float).reshape(-1)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"block {name!r}: params must be finite, got {values.tolist()}")
        path = Path(library).expanduser()
        if not path.is_file():
            raise ValueError(f"block {name!r}: kernel library {str(path)!r} does not exist")
        self.library = str(path.resolve())
        self.symbol = str(symbol)
        self.parameters = {"library": self.library, "symbol": self.symbol,
                           "params": values.tolist()}
        from . import _engine  # the Kernel type and the loader

        try:
            self.kernel = _engine.load_kernel(self.library, self.symbol, values.tolist(),
                                              block=name)
        except ValueError as exc:
            raise ValueError(f"block {name!r}: {exc}") from None
        self._out = {p.name: np.zeros(p.width) for p in self.output_ports}
        self._outs = [self._out[p.name] for p in self.output_ports]
        self._bit = {p.name: 1 << j for j, p in enumerate(self.output_ports)}
        self._all = (1 << len(self.output_ports)) - 1
        self._in_names = all_in

    def _inputs(self, inputs: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        out = []
        for p in self.input_ports:
            x = inputs[p.name]
            if not isinstance(x, np.ndarray) or x.shape != (p.width,):
                raise ValueError(f"block {self.name!r}: input {p.name!r} must have shape "
                                 f"({p.width},), got {getattr(x, 'shape', type(x).__name__)}")
            out.append(x)
        return out

    def reset(self, t0: float) -> None:
        self.kernel.reset(float(t0))

    def partial_outputs(self, t: float, inputs: Mapping[str, np.ndarray],
                        ports: Sequence[str]) -> Mapping[str, np.ndarray]:
        """Only the output ports `ports` (the master's per-port schedule)."""
        mask = 0
        for p in ports:
            mask |= self._bit[p]
        self.kernel.outputs(float(t), self._inputs(inputs), self._outs, mask)
        return self._out

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        self.kernel.outputs(float(t), self._inputs(inputs), self._outs, self._all)
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        if self.kernel.has_update:
            self.kernel.update(float(t), self._inputs(inputs))

    def __repr__(self) -> str:
        return f"NativeBlock({self.name!r}, {self.library!r})"
