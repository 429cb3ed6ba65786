"""Ports and the shared block scaffolding.

`Port` has the same fields as `cosim.core.protocol.Port`, so blocks here satisfy the master's
block protocol by shape without importing `cosim` (imports flow plant -> controllers ->
cosim, never back).

Input checking is split in two so that the per-step path stays cheap: `outputs()` only
compares shapes (tens of ns per port) and relies on a single finiteness test of its
result (NaN and inf propagate) or on the C++ core's own argument checks; when either
trips, `check_inputs` runs the full diagnosis and raises a ValueError that names the
block, the port and the offending value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Port:
    """A named vector signal; for an output, `depends_on` lists the input ports it
    reads at the same instant (direct feedthrough); `dtype` the numpy type of its array
    (float64 for every controller signal)."""

    name: str
    width: int
    depends_on: tuple[str, ...] = ()
    unit: str = ""
    description: str = ""
    dtype: Any = np.float64

    def __post_init__(self) -> None:
        object.__setattr__(self, "dtype", np.dtype(self.dtype))


def tracking_inputs(n: int) -> tuple[Port, ...]:
    """The reference and measured-state inputs of a tracking controller."""
    return (
        Port("q_d", n, (), "rad", "desired positions"),
        Port("qd_d", n, (), "rad/s", "desired velocities"),
        Port("qdd_d", n, (), "rad/s^2", "desired accelerations"),
        Port("q", n, (), "rad", "measured positions"),
        Port("qd", n, (), "rad/s", "measured velocities"),
    )


def as_vector(value: Any, n: int | None, what: str, *, allow_inf: bool = False) -> np.ndarray:
    """`value` (scalar or sequence) as a float vector of length n (n=None: its own length)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: not numeric: {value!r}") from None
    if arr.ndim == 0:
        if n is None:
            raise ValueError(f"{what}: a scalar needs an explicit width (dof)")
        arr = np.full(n, float(arr))
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        raise ValueError(f"{what}: expected {n if n is not None else 'a'} values, got shape "
                         f"{arr.shape}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if np.any(bad):
        raise ValueError(f"{what}: not finite: {arr.tolist()}")
    return arr


def finite(x: np.ndarray) -> bool:
    """One cheap test for NaN/inf anywhere in a small vector (about 0.3 us)."""
    return math.isfinite(float(np.dot(x, x)))


class BlockBase:
    """Common attributes of the blocks in this package (see cosim.core.protocol.Block).

    `validate_inputs`: check input shapes and output finiteness on every call (the
    default, for a block used alone). The cosim master turns it off: it checks every
    width before the run and every signal's finiteness at every step itself.
    """

    validate_inputs: bool = True

    name: str
    input_ports: tuple[Port, ...]
    output_ports: tuple[Port, ...]
    sample_time: float
    parameters: dict[str, Any]

    def _init_block(self, name: str, inputs: tuple[Port, ...], outputs: tuple[Port, ...],
                    sample_time: float, parameters: dict[str, Any]) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"block name must be a non-empty string, got {name!r}")
        st = float(sample_time)
        if not math.isfinite(st) or st < 0.0:
            raise ValueError(f"{name}: sample_time must be finite and >= 0, got {sample_time}")
        self.name = name
        self.input_ports = inputs
        self.output_ports = outputs
        self.sample_time = st
        self.parameters = parameters
        self._shapes = tuple((p.name, (p.width,)) for p in inputs)
        # All outputs back to back in one buffer: a logger copies them as one piece.
        flat = np.zeros(sum(p.width for p in outputs))
        offsets = np.cumsum([0] + [p.width for p in outputs])
        self._out: dict[str, np.ndarray] = {
            p.name: flat[offsets[i]:offsets[i + 1]] for i, p in enumerate(outputs)}

    def reset(self, t0: float) -> None:  # stateless blocks
        return None

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:  # stateless blocks
        return None

    def check_inputs(self, inputs: Mapping[str, np.ndarray]) -> None:
        """Raise ValueError naming block, port and value for a missing, mis-sized or
        non-finite input."""
        for port in self.input_ports:
            if port.name not in inputs:
                raise ValueError(f"block '{self.name}': input '{port.name}' is missing")
            x = inputs[port.name]
            if not isinstance(x, np.ndarray) or x.dtype != np.float64:
                raise ValueError(
                    f"block '{self.name}': input '{port.name}' must be a float64 numpy array, "
                    f"got {type(x).__name__} {getattr(x, 'dtype', '')}"
                )
            if x.shape != (port.width,):
                raise ValueError(
                    f"block '{self.name}': input '{port.name}' must have shape "
                    f"({port.width},), got {x.shape}"
                )
            bad = np.flatnonzero(~np.isfinite(x))
            if bad.size:
                raise ValueError(
                    f"block '{self.name}': input '{port.name}'[{bad[0]}] is not finite "
                    f"({x[bad[0]]})"
                )

    def _fail(self, inputs: Mapping[str, np.ndarray], exc: BaseException | None = None) -> None:
        """Called when the cheap checks trip: diagnose precisely, or report the output."""
        self.check_inputs(inputs)
        if exc is not None:
            raise ValueError(f"block '{self.name}': evaluation failed: {exc}") from exc
        raise ValueError(f"block '{self.name}': outputs are not finite although the inputs are")

    def _check_shapes(self, inputs: Mapping[str, np.ndarray]) -> None:
        if not self.validate_inputs:
            return
        for key, shape in self._shapes:
            if inputs[key].shape != shape:
                self._fail(inputs)
