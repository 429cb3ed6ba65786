"""Small utility blocks for diagrams: a unit delay (breaks algebraic loops) and a constant."""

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
    """A constant vector output."""

    def __init__(self, value: Any, *, name: str = "const") -> None:
        v = np.atleast_1d(np.asarray(value, dtype=float)).copy()
        if not np.all(np.isfinite(v)):
            raise ValueError(f"block {name!r}: value is not finite: {v.tolist()}")
        self.name = name
        self.input_ports: tuple[Port, ...] = ()
        self.output_ports = (Port("y", v.size),)
        self.sample_time = 0.0
        self.parameters = {"value": v.tolist()}
        self._out = {"y": v}

    def reset(self, t0: float) -> None:
        pass

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        pass
