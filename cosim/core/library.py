"""Small utility blocks for diagrams: a unit delay (breaks algebraic loops), a constant and a
type cast."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .protocol import Port


class UnitDelay:
    """y(t_k) = u(t_{k-1}); y(t_0) = `initial`. Its output does not depend directly on its
    input, so it breaks an algebraic loop (Simulink's Unit Delay, 1/z)."""

    def __init__(self, width: int, *, name: str = "delay", initial: Any = 0.0,
                 sample_time: float = 0.0) -> None:
        if int(width) < 1:
            raise ValueError(f"block {name!r}: width must be >= 1, got {width}")
        self.name = name
        self.input_ports = (Port("u", int(width)),)
        self.output_ports = (Port("y", int(width)),)
        self.sample_time = float(sample_time)
        self._initial = np.broadcast_to(np.asarray(initial, dtype=float), (int(width),)).copy()
        self.parameters = {"width": int(width), "initial": self._initial.tolist()}
        self._state = self._initial.copy()
        self._out = {"y": np.empty(int(width))}

    def reset(self, t0: float) -> None:
        self._state[:] = self._initial

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        self._out["y"][:] = self._state
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        self._state[:] = inputs["u"]


class Constant:
    """A constant vector output, of type `dtype` (float64, int32 or bool)."""

    def __init__(self, value: Any, *, name: str = "const", dtype: Any = "float64") -> None:
        dt = _cast_type(name, "dtype", dtype)
        raw = np.atleast_1d(np.asarray(value))
        if dt.kind != "f" and not np.array_equal(raw, raw.astype(dt)):
            raise ValueError(f"block {name!r}: value {raw.tolist()} is not {dt.name}")
        v = raw.astype(dt)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"block {name!r}: value is not finite: {v.tolist()}")
        self.name = name
        self.input_ports: tuple[Port, ...] = ()
        self.output_ports = (Port("y", v.size, dtype=dt),)
        self.sample_time = 0.0
        self.parameters = {"value": v.tolist()}
        self._out = {"y": v}

    def reset(self, t0: float) -> None:
        pass

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        pass


_CAST_TYPES = ("float64", "int32", "bool")


def _cast_type(name: str, what: str, dtype: Any) -> np.dtype:
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt is None or dt.name not in _CAST_TYPES:
        raise ValueError(f"block {name!r}: {what} {dtype!r} is not a signal type (give one "
                         f"of {', '.join(_CAST_TYPES)})")
    return dt


class Cast:
    """y = u converted to `dtype` (Simulink's Data Type Conversion): the explicit block
    between ports of different types, which the diagram never connects directly. `source`
    is the input's type. Float to integer rounds toward zero, as C and Simulink's default
    do; anything nonzero is True. A non-finite float, or one outside int32, has no integer
    value: ValueError naming the block."""

    def __init__(self, name: str, width: int, dtype: Any, *, source: Any = "float64") -> None:
        if int(width) < 1:
            raise ValueError(f"block {name!r}: width must be >= 1, got {width}")
        self.name = name
        self.dtype = _cast_type(name, "dtype", dtype)
        self.source = _cast_type(name, "source", source)
        self.input_ports = (Port("u", int(width), dtype=self.source),)
        self.output_ports = (Port("y", int(width), ("u",), dtype=self.dtype),)
        self.sample_time = 0.0
        self.parameters = {"width": int(width), "dtype": self.dtype.name,
                           "source": self.source.name}
        self._out = {"y": np.zeros(int(width), dtype=self.dtype)}
        self._checked = self.source.kind == "f" and self.dtype.kind == "i"
        info = np.iinfo(np.int32)
        self._range = (float(info.min), float(info.max))

    def reset(self, t0: float) -> None:
        pass

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        u = inputs["u"]
        if self._checked and not (np.all(np.isfinite(u)) and self._range[0] <= u.min()
                                  and u.max() <= self._range[1]):
            raise ValueError(f"block {self.name!r}: input u = {u.tolist()} has no int32 "
                             "value (not finite or out of range)")
        np.copyto(self._out["y"], u, casting="unsafe")
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        pass
