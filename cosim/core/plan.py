"""A diagram compiled for a run at one base step: what both engines execute.

`Plan(diagram, step, log_every=..., log=..., algorithm=...)` checks the sample times against
the step and fixes, before the first step, everything that does not change during a run: the
schedule (without the ports nobody reads or logs of a block that settles its ports one by
one), each block's period in base steps, the driver of every input, and the log (its ports,
their widths and their columns in a log row). The schedule of the "ordered" algorithm is the
diagram's per-port feedthrough order; under "jacobi" every block reads the previous
communication point's outputs, so the order does not matter and is the blocks' declaration
order, one call per block (no algebraic loop can arise). The Python master (master.py) and
the native engine (native_engine.py) both run a Plan.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .diagram import Call, Diagram
from .protocol import dtype_of, has, member
from .run import reset_error

ALGORITHMS = ("ordered", "jacobi")
"""The co-simulation algorithms of a Plan (cosim.Master's `algorithm`)."""


class Plan:
    """The compiled run of `diagram` at base step `step` (the caller has checked both).

    - `algorithm`: "ordered" or "jacobi" (checked by the caller).
    - `schedule`: the `Call`s in evaluation order; `period[block]`: base steps between the
      block's sample hits; `drivers[(block, input)]`: the (block, output) it reads.
    - `log_ports`: the logged (block, output) pairs in schedule order; `widths[key]`: every
      output's width; `offsets[key]`: a logged port's (lo, hi) columns in a log row of
      `log_width` values (time not included).
    """

    def __init__(self, diagram: Diagram, step: float, *, log_every: int = 1,
                 log: str | Sequence[str] = "all", algorithm: str = "ordered") -> None:
        self.diagram, self.step, self.log_every = diagram, step, log_every
        self.algorithm = algorithm
        if not diagram.blocks:
            raise ValueError("the diagram has no blocks")
        self.drivers = diagram.drivers()
        self.logged = _logged(diagram, set(self.drivers.values()), log)
        # Ports nobody reads and nobody logs are not evaluated, where a block can settle
        # ports one by one (an FMU's feedthrough outputs cost a dynamics evaluation).
        self.schedule: list[Call] = []
        for c in self._order():
            ports = c.ports
            if has(diagram.blocks[c.block], "partial_outputs"):
                ports = tuple(p for p in ports if (c.block, p) in self.logged)
                if not ports:
                    continue
            self.schedule.append(Call(c.block, ports))
        for blk in diagram.blocks.values():
            if has(blk, "validate_inputs"):
                # Widths are checked above and every signal's finiteness at every step.
                blk.validate_inputs = False
        self.period = {name: _period(name, blk.sample_time, step)
                       for name, blk in diagram.blocks.items()}
        self.log_ports = [(c.block, p) for c in self.schedule for p in c.ports
                          if (c.block, p) in self.logged]
        self.widths = {(b, p.name): p.width for b, blk in diagram.blocks.items()
                       for p in blk.output_ports}
        self.dtypes = {(b, p.name): dtype_of(p) for b, blk in diagram.blocks.items()
                       for p in blk.output_ports}
        self.offsets: dict[tuple[str, str], tuple[int, int]] = {}
        total = 0
        for key in self.log_ports:
            self.offsets[key] = (total, total + self.widths[key])
            total += self.widths[key]
        self.log_width = total

    def _order(self) -> list[Call]:
        """The calls of one instant before the unread ports are dropped: the feedthrough
        order (ordered), or every block once with all its ports (jacobi)."""
        if self.algorithm == "ordered":
            return self.diagram.schedule()
        return [Call(name, tuple(p.name for p in blk.output_ports))
                for name, blk in self.diagram.blocks.items() if blk.output_ports]

    @property
    def blocks(self) -> dict[str, Any]:
        return self.diagram.blocks

    def log_columns(self) -> list[str]:
        """Flat names of the logged columns, "time" first (`block.port[i]`, 1-based)."""
        return ["time"] + [f"{b}.{p}[{i + 1}]" for b, p in self.log_ports
                           for i in range(self.widths[(b, p)])]

    def log_dtypes(self) -> dict[str, np.dtype]:
        """The logged columns of a type other than float64 (an FMU's Integer or Boolean
        port), by flat name: the log file stores them in their own type."""
        return {f"{b}.{p}[{i + 1}]": self.dtypes[(b, p)] for b, p in self.log_ports
                if self.dtypes[(b, p)] != np.float64 for i in range(self.widths[(b, p)])}

    def log_rows(self, t_end: float, t0: float = 0.0) -> int:
        """Samples a complete run from t0 to t_end logs."""
        return int(round((t_end - t0) / self.step)) // self.log_every + 1

    def reset_blocks(self, t0: float) -> None:
        """Give each block its own period (`bind_step`, where it has one) and reset it."""
        for name, blk in self.diagram.blocks.items():
            bind = member(blk, "bind_step")
            if bind is not None:
                bind(self.period[name] * self.step)
            try:
                blk.reset(t0)
            except Exception as exc:
                raise reset_error(name, t0, exc) from exc

    def settles_by_port(self, name: str) -> bool:
        """Whether block `name` computes only the ports of each call (else all of them)."""
        return member(self.diagram.blocks[name], "partial_outputs") is not None

    def evaluator(self, call: Call) -> Callable[[float, Mapping[str, np.ndarray]], Any]:
        """outputs(t, inputs) for one schedule call: the block's `outputs`, or, for a block
        that settles its ports one by one, the call that settles these only (its
        `evaluator`, with the ports resolved once, where it has one)."""
        block, ports = self.diagram.blocks[call.block], call.ports
        partial = member(block, "partial_outputs")
        if partial is None or len(ports) == len(block.output_ports):
            return block.outputs
        if has(block, "evaluator"):
            return block.evaluator(ports)
        return lambda t, inputs: partial(t, inputs, ports)


def _logged(diagram: Diagram, connected: set[tuple[str, str]],
            log: str | Sequence[str]) -> set[tuple[str, str]]:
    """The (block, port) outputs a run logs: all, the connected ones, or the connected ones
    and those named 'block.port'."""
    outputs = [(b, p.name) for b, blk in diagram.blocks.items() for p in blk.output_ports]
    if log == "all":
        return set(outputs)
    if log == "connected":
        return connected
    if isinstance(log, str):
        raise ValueError(f"log must be 'all', 'connected' or a list of 'block.port' "
                         f"names, got {log!r}")
    extra = set()
    for ref in log:
        b, _, p = str(ref).partition(".")
        if (b, p) not in outputs:
            raise ValueError(f"log: no output {ref!r} in the diagram")
        extra.add((b, p))
    return connected | extra


def _period(name: str, sample_time: Any, step: float) -> int:
    """A block's sample time as a whole number of base steps (1 for sample time 0)."""
    ts = float(sample_time)
    if ts < 0.0 or not np.isfinite(ts):
        raise ValueError(f"block {name!r}: sample_time must be >= 0, got {ts}")
    r = 1 if ts == 0.0 else int(round(ts / step))
    if ts and (r < 1 or abs(r * step - ts) > 1e-9 * ts):
        raise ValueError(
            f"block {name!r}: sample_time {ts} s is not an integer multiple of the "
            f"base step {step} s"
        )
    return r
