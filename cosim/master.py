"""The fixed-step co-simulation master.

One base step H. At every instant t_k = t0 + k H the master (1) evaluates the outputs
of the blocks in the diagram's per-port order (Gauss-Seidel: the controller sees the
plant's outputs of the same instant, and the plant's feedthrough outputs see the
controller's new inputs), (2) logs every output, (3) lets every block whose sample hit
this is advance its state from t_k to t_k + its period (the FMU steps with its own
solver). A block with period r H (r integer) runs at every r-th step; its outputs are
held in between (zero-order hold), and it samples its inputs at its hits.

Signals are passed by reference: a consumer's input *is* the driver's output array, so
the loop copies nothing but the log row (notes §7; no per-step allocation).
"""

from __future__ import annotations

import sys
import time as _time
from collections.abc import Callable
from typing import Any

import numpy as np

from .diagram import Diagram
from .result import Result


class SimulationError(RuntimeError):
    """The run stopped: a failing block or a non-finite signal. `result` holds the log up
    to and including the failing instant."""

    def __init__(self, message: str, result: Result) -> None:
        super().__init__(message)
        self.result = result


class _Progress:
    """A plain stderr progress bar (no dependency), redrawn at most every 1 %."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.next = total, label, 0
        self.t0 = _time.perf_counter()

    def __call__(self, k: int) -> None:
        if k < self.next:
            return
        self.next = k + max(1, self.total // 100)
        frac = k / self.total
        bar = "#" * int(30 * frac)
        el = _time.perf_counter() - self.t0
        eta = el / frac - el if frac > 0 else 0.0
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}% eta {eta:5.1f} s")
        if k >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


class Master:
    """Runs a diagram with base step `step`. `log_every`: keep every n-th sample."""

    def __init__(self, diagram: Diagram, step: float, *, log_every: int = 1,
                 progress: bool | None = None) -> None:
        if not np.isfinite(step) or step <= 0.0:
            raise ValueError(f"step must be > 0, got {step}")
        if int(log_every) < 1:
            raise ValueError(f"log_every must be a positive integer, got {log_every}")
        self.diagram = diagram
        self.step = float(step)
        self.log_every = int(log_every)
        self.progress = progress
        self.schedule = diagram.schedule()
        self.drivers = diagram.drivers()
        self.period: dict[str, int] = {}
        for name, blk in diagram.blocks.items():
            ts = float(blk.sample_time)
            if ts < 0.0 or not np.isfinite(ts):
                raise ValueError(f"block {name!r}: sample_time must be >= 0, got {ts}")
            r = 1 if ts == 0.0 else int(round(ts / self.step))
            if ts and (r < 1 or abs(r * self.step - ts) > 1e-9 * ts):
                raise ValueError(
                    f"block {name!r}: sample_time {ts} s is not an integer multiple of the "
                    f"base step {self.step} s"
                )
            self.period[name] = r

    def run(self, t_end: float, t0: float = 0.0,
            on_step: Callable[[int, float], None] | None = None) -> Result:
        """Simulate from t0 to t_end; returns the logged Result."""
        H = self.step
        n_steps = int(round((t_end - t0) / H))
        if n_steps < 1:
            raise ValueError(f"t_end {t_end} must be at least one step after t0 {t0}")
        blocks = self.diagram.blocks
        for name, blk in blocks.items():
            bind = getattr(blk, "bind_step", None)
            if bind is not None:
                bind(self.period[name] * H)
            blk.reset(t0)
        # One input mapping per block, filled with references to the driver outputs
        # after the first evaluation of each driver.
        inputs: dict[str, dict[str, np.ndarray]] = {
            name: {p.name: np.zeros(p.width) for p in blk.input_ports}
            for name, blk in blocks.items()
        }
        consumers: dict[tuple[str, str], list[tuple[str, str]]] = {}
        for (db, dp), (sb, sp) in self.drivers.items():
            consumers.setdefault((sb, sp), []).append((db, dp))
        # The log: every output port of every block, in schedule order.
        log_ports = [(c.block, p) for c in self.schedule for p in c.ports]
        widths = {(b, p.name): p.width for b, blk in blocks.items() for p in blk.output_ports}
        offsets, total = {}, 0
        for key in log_ports:
            offsets[key] = (total, total + widths[key])
            total += widths[key]
        n_log = n_steps // self.log_every + 1
        log = np.full((n_log, total), np.nan)
        times = t0 + H * self.log_every * np.arange(n_log)
        scratch = np.empty(total)
        out_refs: dict[tuple[str, str], np.ndarray] = {}
        calls = []
        for c in self.schedule:
            blk = blocks[c.block]
            partial = getattr(blk, "partial_outputs", None)
            whole = len(c.ports) == len(blk.output_ports)
            fn = None if (whole or partial is None) else partial
            # [name, block, ports, partial fn, inputs, period, copy outputs?]
            calls.append([c.block, blk, c.ports, fn, inputs[c.block], self.period[c.block], False])
        updates = [(blk, inputs[name], self.period[name]) for name, blk in blocks.items()]
        show = self.progress if self.progress is not None else (
            sys.stderr.isatty() and n_steps >= 20000)
        bar = _Progress(n_steps, "simulating") if show else None
        arrays: list[np.ndarray] = []
        n_logged = 0
        k, t = 0, t0
        try:
            for k in range(n_steps + 1):
                t = t0 + k * H
                for call in calls:
                    name, blk, ports, fn, ins, r, copy = call
                    if k % r:
                        continue
                    outs = fn(t, ins, ports) if fn is not None else blk.outputs(t, ins)
                    if copy:
                        for p in ports:
                            np.copyto(out_refs[(name, p)], outs[p])
                    elif k < 2 * r:  # first two hits
                        call[6] = self._bind(name, ports, outs, out_refs, widths, consumers,
                                             inputs)
                if k == 0:
                    arrays = [out_refs[key] for key in log_ports]
                logged = k % self.log_every == 0
                row = log[k // self.log_every] if logged else scratch
                np.concatenate(arrays, out=row)
                if not np.isfinite(row.sum()):
                    if not logged:  # keep the failing instant in the partial log
                        times[n_logged] = t
                        log[n_logged] = row
                    n_logged += 1
                    raise _NonFinite(self._name_bad(row, log_ports, offsets, t))
                n_logged += logged
                if on_step is not None:
                    on_step(k, t)
                if bar is not None:
                    bar(k)
                if k == n_steps:
                    break
                for blk, ins, r in updates:
                    if k % r == 0:
                        blk.update(t, ins)
        except Exception as exc:  # keep the partial log and say where it stopped
            msg = str(exc) if isinstance(exc, _NonFinite) else (
                f"run stopped at t = {t:.6g} s (step {k}): {type(exc).__name__}: {exc}")
            if not isinstance(exc, _NonFinite) and arrays and n_logged < n_log:
                # A block failed mid-instant (e.g. an FMU refusing a NaN input): log what
                # the signals hold now, and name a non-finite one as the cause.
                np.concatenate(arrays, out=scratch)
                times[n_logged] = t
                log[n_logged] = scratch
                n_logged += 1
                if not np.isfinite(scratch.sum()):
                    msg = f"{self._name_bad(scratch, log_ports, offsets, t)}; {msg}"
            result = self._result(times[:n_logged], log[:n_logged], log_ports, offsets)
            result.error = msg
            if bar is not None:
                sys.stderr.write("\n")
            raise SimulationError(msg, result) from (None if isinstance(exc, _NonFinite) else exc)
        return self._result(times, log, log_ports, offsets)

    @staticmethod
    def _bind(name: str, ports: tuple[str, ...], outs: Any,
              out_refs: dict[tuple[str, str], np.ndarray], widths: dict[tuple[str, str], int],
              consumers: dict[tuple[str, str], list[tuple[str, str]]],
              inputs: dict[str, dict[str, np.ndarray]]) -> bool:
        """Wire a block's output arrays into its consumers' inputs (first call), and on
        the second call tell whether the block returns fresh arrays (then they are copied
        into the first ones at every call)."""
        copy = False
        for p in ports:
            arr = outs[p]
            ref = out_refs.get((name, p))
            if ref is None:
                arr = np.ascontiguousarray(arr, dtype=float)
                if arr.shape != (widths[(name, p)],):
                    raise ValueError(f"block {name!r}: output {p!r} has shape {arr.shape}, "
                                     f"declared width {widths[(name, p)]}")
                out_refs[(name, p)] = arr
                for db, dp in consumers.get((name, p), ()):
                    inputs[db][dp] = arr
            elif ref is not arr:
                np.copyto(ref, arr)
                copy = True
        return copy

    @staticmethod
    def _name_bad(row: np.ndarray, log_ports: list[tuple[str, str]],
                  offsets: dict[tuple[str, str], tuple[int, int]], t: float) -> str:
        for key in log_ports:
            lo, hi = offsets[key]
            bad = np.flatnonzero(~np.isfinite(row[lo:hi]))
            if bad.size:
                return (f"signal {key[0]}.{key[1]}[{bad[0] + 1}] = {row[lo + bad[0]]} is not "
                        f"finite at t = {t:.6g} s (output of block {key[0]!r})")
        return f"non-finite signal at t = {t:.6g} s"

    @staticmethod
    def _result(times: np.ndarray, log: np.ndarray, log_ports: list[tuple[str, str]],
                offsets: dict[tuple[str, str], tuple[int, int]]) -> Result:
        signals = {f"{b}.{p}": log[:, offsets[(b, p)][0]:offsets[(b, p)][1]]
                   for b, p in log_ports}
        return Result(times, signals)


class _NonFinite(RuntimeError):
    pass


def simulate(diagram: Diagram, t_end: float, step: float, **kwargs: Any) -> Result:
    """Run `diagram` from 0 to `t_end` with base step `step` (a one-call Master)."""
    return Master(diagram, step, **{k: v for k, v in kwargs.items()
                                    if k in ("log_every", "progress")}).run(t_end)
