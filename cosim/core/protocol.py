"""The block protocol the master drives (Simulink's mdlOutputs / mdlUpdate split).

A block declares its ports and sample time; the diagram, not the block, decides the
order of evaluation from the per-port feedthrough (`Port.depends_on`). Blocks in
`controllers/` satisfy this protocol by shape and never import `cosim`.

Data flow without per-step allocation: the master builds one `inputs` mapping per
block before the run; after the first two sample hits its entries are the driver blocks'
own output arrays (signals by reference), so read `inputs[...]` at every call rather than
keeping an array from an earlier one. `outputs(t, inputs)` returns the block's own
mapping of preallocated output arrays, overwritten on every call. A block tested alone
can be fed a plain dict of numpy arrays.

`Block` is what every block has. A block may also have any of the optional members below
(`PartialOutputs`, `Evaluator`, `BindsStep`, `ValidatesInputs`, `OwnsKernel`); the masters
ask for one only through `has` and `member`, which refuse a name this module does not
declare, so everything a master can use of a block is written down here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Port:
    """A named vector signal. For an output, `depends_on` names the input ports that it
    depends on directly (same-instant feedthrough); an empty tuple means the output is a
    function of the block's state alone. `dtype`: the numpy type of the signal's array
    (float64 unless the block says otherwise: an FMU's Integer or Boolean variable); the
    diagram connects only ports of one dtype."""

    name: str
    width: int
    depends_on: tuple[str, ...] = ()
    unit: str = ""
    description: str = ""
    dtype: Any = np.float64

    def __post_init__(self) -> None:
        object.__setattr__(self, "dtype", np.dtype(self.dtype))


def dtype_of(port: Any) -> np.dtype:
    """A port's dtype; float64 for a port of a block that declares none (a controller
    block's own port class)."""
    return np.dtype(getattr(port, "dtype", np.float64))


@runtime_checkable
class Block(Protocol):
    """What the master needs of a block.

    - `name`: unique in a diagram.
    - `input_ports`, `output_ports`: the declared ports.
    - `sample_time`: seconds between updates; 0.0 means every base step of the master.
      The master calls `outputs` and `update` at the block's sample hits and holds the
      outputs in between (zero-order hold).
    - `parameters`: the block's parameters, for printing and metadata.
    - `reset(t0)`: back to the initial state at time t0.
    - `outputs(t, inputs)`: compute the outputs at t from the inputs at t (only the
      inputs named in `depends_on` may be read for the outputs that list them).
    - `update(t, inputs)`: advance the discrete state from t to t + sample_time.
    """

    name: str
    input_ports: tuple[Port, ...]
    output_ports: tuple[Port, ...]
    sample_time: float
    parameters: Mapping[str, Any]

    def reset(self, t0: float) -> None: ...

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]: ...

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None: ...


# ---------------------------------------------------------------- optional members
@runtime_checkable
class PartialOutputs(Protocol):
    """A block that settles its output ports one by one (an FMU, whose feedthrough outputs
    cost a dynamics evaluation): the master then calls it once per schedule entry for just
    that entry's ports, and skips ports nobody reads or logs."""

    def partial_outputs(self, t: float, inputs: Mapping[str, np.ndarray],
                        ports: Sequence[str]) -> Mapping[str, np.ndarray]: ...


@runtime_checkable
class Evaluator(Protocol):
    """With `partial_outputs`: `evaluator(ports)` is partial_outputs(t, inputs, ports) as a
    callable(t, inputs) with the ports resolved once (asked for after `reset`)."""

    def evaluator(self, ports: Sequence[str]) -> Callable[[float, Mapping[str, np.ndarray]],
                                                          Mapping[str, np.ndarray]]: ...


@runtime_checkable
class BindsStep(Protocol):
    """A block that wants its own period in seconds (the master's base step times its
    sample-time ratio) before every reset: an FMU's communication step."""

    def bind_step(self, step: float) -> None: ...


@runtime_checkable
class ValidatesInputs(Protocol):
    """A block that checks its inputs' shapes and its outputs' finiteness at every call;
    the master sets it False, since it checks the widths once and every signal's
    finiteness at every step itself."""

    validate_inputs: bool


@runtime_checkable
class OwnsKernel(Protocol):
    """A block run by a native kernel it holds and resets itself (cosim.NativeBlock): the
    native engine does not reset that kernel a second time."""

    kernel: Any


REQUIRED = ("name", "input_ports", "output_ports", "sample_time", "outputs", "update",
            "reset")
"""The members a diagram refuses a block without, in the order it checks them."""

OPTIONAL: dict[str, type] = {
    "partial_outputs": PartialOutputs,
    "evaluator": Evaluator,
    "bind_step": BindsStep,
    "validate_inputs": ValidatesInputs,
    "kernel": OwnsKernel,
}
"""Every optional member a master may use, with the protocol that documents it."""

METHODS = ("outputs", "update", "reset", "partial_outputs", "evaluator")
"""The methods a master calls on a block: one of them set on the instance (not the class)
means the block no longer behaves as its class, so a native stand-in for the class is off."""


def _declared(name: str) -> str:
    if name not in OPTIONAL:
        raise KeyError(f"{name!r} is not an optional member of the block protocol "
                       f"(declared: {', '.join(OPTIONAL)})")
    return name


def has(block: Any, name: str) -> bool:
    """Whether `block` has the optional protocol member `name`."""
    return hasattr(block, _declared(name))


def member(block: Any, name: str) -> Any:
    """The optional protocol member `name` of `block`, or None where it has none."""
    return getattr(block, _declared(name), None)


def not_a_block(block: Any) -> str | None:
    """Why `block` is not a block (the first required member it lacks), or None."""
    for name in REQUIRED:
        if not hasattr(block, name):
            return f"{getattr(block, 'name', block)!r} is not a block: it has no '{name}'"
    return None


def replaced_on_instance(block: Any) -> bool:
    """Whether one of the called methods is set on this instance, replacing its class's."""
    own = vars(block)
    return any(name in own for name in METHODS)
