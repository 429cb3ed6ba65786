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
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Port:
    """A named vector signal. For an output, `depends_on` names the input ports that it
    depends on directly (same-instant feedthrough); an empty tuple means the output is a
    function of the block's state alone."""

    name: str
    width: int
    depends_on: tuple[str, ...] = ()
    unit: str = ""
    description: str = ""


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
