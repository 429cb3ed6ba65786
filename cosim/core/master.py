"""The fixed-step co-simulation master.

One base step H. At every instant t_k = t0 + k H the master (1) evaluates the outputs
of the blocks in the diagram's per-port order (Gauss-Seidel: the controller sees the
plant's outputs of the same instant, and the plant's feedthrough outputs see the
controller's new inputs), (2) logs every output, (3) lets every block whose sample hit
this is advance its state from t_k to t_k + its period (the FMU steps with its own
solver). A block with period r H (r integer) runs at every r-th step; its outputs are
held in between (zero-order hold), and it samples its inputs at its hits.

Signals are passed by reference: a consumer's input *is* the driver's output array, so
the loop copies nothing but the log row (docs/references.md §7; no per-step allocation).

That is the "ordered" algorithm (the default). `algorithm="jacobi"` is the one of FMI
masters such as libcosim's fixed-step algorithm and `fmpy.ssp.simulate_ssp`: every block
steps on the outputs of the previous communication point, so a block's outputs at t_k read
its inputs as they were at t_{k-1} (see `Master`). Both run the same loop; only the wiring
differs (`Master._calls`): under jacobi each block reads its outputs from a held copy of its
inputs, refreshed after every block's outputs at an instant are settled.

`Master._run` is that loop in plain Python, written to be read in one sitting: it is the
reference the native engine (native_engine.py) is tested against; the native engine
carries the speed. Both run the same `Plan` (plan.py) with the same run vocabulary
(run.py).
"""

from __future__ import annotations

import math
import numbers
import signal
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..results.outputs import OutputError
from ..results.result import Result
from .diagram import Diagram
from .plan import ALGORITHMS, Plan
from .protocol import dtype_of
from .run import (
    LogBuffer,
    LogSink,
    SimulationError,
    SimulationInterrupted,
    StopFlag,
    check_span,
    failure,
    interrupted_message,
    interruption,
    is_noop,
    name_bad,
    progress_bar,
    reset_error,
    stopped_message,
)

# The run's errors and messages live in run.py (shared with the native engine); they are
# importable from here too, where they have always been.
__all__ = ["LogSink", "Master", "SimulationError", "SimulationInterrupted",
           "interrupted_message", "name_bad", "reset_error", "simulate", "stopped_message"]


def _real(name: str, value: Any) -> float:
    """A finite real number, or a TypeError/ValueError naming the argument."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number (seconds), got {value!r} "
                        f"({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


class Master:
    """Runs a diagram with base step `step`. `log_every`: keep every n-th sample.

    `engine`: "python" runs this module's loop (the reference); "native" runs the compiled
    engine (cosim/core/native_engine.py: the same schedule in C++, blocks without a native
    kernel called back in Python) or raises cosim.engine.EngineUnavailable saying why it
    cannot; "auto" (the default) runs native where it can and the Python loop otherwise:
    when the compiled module is missing, or when `run` gets an `on_step` callback (it may
    read the Python blocks' state, which natively run blocks do not keep up to date). The
    two engines give the same log (tests/test_native_engine.py); `Result.engine` says which
    ran ("native", "mixed" or "python"). `plan` is the compiled diagram both engines run.

    `algorithm`: how the blocks exchange signals within a step.

    - "ordered" (the default, Simulink-like): at t_k the outputs are evaluated in the
      diagram's feedthrough order, so a block with direct feedthrough sees its drivers'
      outputs of the same instant t_k; an algebraic loop is a DiagramError.
    - "jacobi" (libcosim's fixed-step algorithm, `fmpy.ssp.simulate_ssp`): every block's
      outputs at t_k are computed from the inputs it held since the previous communication
      point t_{k-1} (its drivers' outputs of t_{k-1}); then every input takes its driver's
      output of t_k, and every block steps from t_k on those (an FMU: set inputs, doStep).
      An output without direct feedthrough (a plant's q) is the same under both; an output
      with it sees its inputs one communication step late, so each block-to-block
      connection into a feedthrough port adds one step of delay around a loop, and an
      algebraic loop is no error. A block with period r H holds, between its hits, the
      inputs of its previous hit. At t0 there is no previous point: the outputs are
      evaluated in passes (each on the inputs the one before left) until the inputs repeat
      bit for bit, at most one pass per output port plus one, which for a diagram without
      an algebraic loop is the ordered algorithm's t0 (as libcosim's initialisation
      iterations give); with a loop the run starts from the last pass. Only the Python
      master runs it: engine="auto" runs jacobi there (`Result.engine` "python"),
      engine="native" refuses it (cosim.engine.EngineUnavailable)."""

    def __init__(self, diagram: Diagram, step: float, *, log_every: int = 1,
                 log: str | Sequence[str] = "all", progress: bool | None = None,
                 engine: str = "auto", algorithm: str = "ordered") -> None:
        if not isinstance(algorithm, str) or algorithm not in ALGORITHMS:
            raise ValueError(f"Master: algorithm must be 'ordered' or 'jacobi', got "
                             f"{algorithm!r}")
        self.algorithm = algorithm
        if not isinstance(engine, str):
            raise TypeError(f"Master: engine must be 'auto', 'native' or 'python', got "
                            f"{engine!r} ({type(engine).__name__})")
        if engine not in ("auto", "native", "python"):
            raise ValueError(f"Master: engine must be 'auto', 'native' or 'python', got "
                             f"{engine!r}")
        self.engine = engine
        if not isinstance(diagram, Diagram):
            raise TypeError(f"Master: diagram must be a cosim.Diagram, got "
                            f"{type(diagram).__name__}")
        step = _real("Master: step", step)
        if step <= 0.0:
            raise ValueError(f"Master: step must be > 0 s, got {step}")
        if isinstance(log_every, bool) or not isinstance(log_every, numbers.Integral):
            raise TypeError(f"Master: log_every must be an integer >= 1, got {log_every!r} "
                            f"({type(log_every).__name__})")
        if log_every < 1:
            raise ValueError(f"Master: log_every must be an integer >= 1, got {log_every}")
        if progress is not None and not isinstance(progress, bool):
            raise TypeError(f"Master: progress must be True, False or None, got {progress!r}")
        self.diagram = diagram
        self.step = step
        self.log_every = int(log_every)
        self.progress = progress
        self.plan = Plan(diagram, step, log_every=self.log_every, log=log,
                         algorithm=algorithm)

    def log_columns(self) -> list[str]:
        """Flat names of the logged columns, "time" first (`block.port[i]`, 1-based)."""
        return self.plan.log_columns()

    def log_rows(self, t_end: float, t0: float = 0.0) -> int:
        """Samples a complete run from t0 to t_end logs."""
        return self.plan.log_rows(t_end, t0)

    def run(self, t_end: float, t0: float = 0.0,
            on_step: Callable[[int, float], None] | None = None, *,
            log_to: LogSink | None = None) -> Result:
        """Simulate from t0 to t_end; returns the logged Result. With `log_to`, the log is
        streamed to that sink in chunks (memory bounded by one chunk) and the Result is the
        sink's. SIGINT/SIGTERM stop the run at a step boundary: SimulationInterrupted with
        the partial log."""
        t_end = _real("run: t_end", t_end)
        t0 = _real("run: t0", t0)
        if on_step is not None and not callable(on_step):
            raise TypeError(f"run: on_step must be callable or None, got {on_step!r}")
        # A diverging run overflows before it turns non-finite: the finiteness check
        # names the signal, so numpy's overflow warnings would only repeat it.
        with StopFlag() as stop, np.errstate(over="ignore"):
            if self.engine != "python":
                from .native_engine import EngineUnavailable, run_native

                try:
                    return run_native(self.plan, t_end, t0, on_step, log_to, stop,
                                      engine=self.engine, progress=self.progress)
                except EngineUnavailable:
                    if self.engine == "native":
                        raise
            return self._run(t_end, t0, on_step, log_to, stop)

    def _run(self, t_end: float, t0: float, on_step: Callable[[int, float], None] | None,
             sink: LogSink | None, stop: StopFlag) -> Result:
        """The reference loop (the native engine is tested against it). At every instant
        t_k = t0 + k H: (1) the outputs, in schedule order, of the blocks with a sample hit
        at t_k (the others hold theirs); (2) the log row, checked for NaN/inf; (3) each
        block with a sample hit at t_k advances its state to t_k + its period."""
        H = self.step
        n_steps = check_span(H, t_end, t0)
        self.plan.reset_blocks(t0)
        log = _Log(self.plan, n_steps, t0, sink)
        calls, updates, start = self._calls()
        bar = progress_bar(self.progress, n_steps)
        k, t = 0, t0
        interrupted = False
        try:
            if start is not None:
                start(t0)
            for k in range(n_steps + 1):
                if stop.signum:  # SIGINT/SIGTERM: stop at this step boundary
                    interrupted = True
                    break
                t = t0 + k * H
                # (1) Outputs in schedule order (Gauss-Seidel): a block reads the outputs
                # settled before it at this instant; a block off its hit holds its outputs.
                for call in calls:
                    if k % call.period == 0:
                        call.evaluate(t)
                if k == 0:  # every output has its array now: the log reads those
                    log.attach(calls)
                log.record(k, t)  # (2) raises _NonFinite naming the first bad signal
                if on_step is not None:
                    on_step(k, t)
                if bar is not None:
                    bar(k)
                if k == n_steps:
                    break
                for update, inputs, period in updates:  # (3)
                    if k % period == 0:
                        update(t, inputs)
        except OutputError:  # the log cannot be written: that is the error, not the run
            log.abort()
            raise
        except KeyboardInterrupt:  # a second Ctrl-C, or one outside the main thread
            stop.signum = stop.signum or signal.SIGINT
            interrupted = True
        except Exception as exc:  # a failing block or a non-finite signal
            if isinstance(exc, _NonFinite):
                msg = str(exc)
            else:
                msg = stopped_message(t, k, exc)
                bad = log.keep_failing_instant(k, t)
                if bad:
                    msg = f"{bad}; {msg}"
            raise failure(msg, log.finish(), bar) from (
                None if isinstance(exc, _NonFinite) else exc)
        result = log.finish()
        if interrupted:
            raise interruption(stop, result, t0, k, n_steps, bar)
        return result

    def _calls(self) -> tuple[list[_Call], list[tuple[Callable[..., Any], dict[str, Any], int]],
                              Callable[[float], None] | None]:
        """The schedule as `_Call`s, the (update, inputs, period) of every block whose
        update does something, and what runs once before the first instant (None, or the
        jacobi start). Each block has one input mapping; it holds zeros until the driver of
        each input first runs, then the driver's output array itself. Under jacobi the
        outputs read a second, held mapping instead, copied from the first at the block's
        hits after all outputs of the instant (the copies are the first `updates`)."""
        plan = self.plan
        blocks = plan.blocks
        inputs: dict[str, dict[str, np.ndarray]] = {
            name: {p.name: np.zeros(p.width, dtype_of(p)) for p in blk.input_ports}
            for name, blk in blocks.items()
        }
        readers: dict[tuple[str, str], list[tuple[dict[str, np.ndarray], str]]] = {}
        for (db, dp), driver in plan.drivers.items():
            readers.setdefault(driver, []).append((inputs[db], dp))
        held = inputs
        if plan.algorithm == "jacobi":
            held = {name: {p: np.zeros_like(a) for p, a in ins.items()}
                    for name, ins in inputs.items()}
        calls = [_Call(c.block, c.ports, plan.period[c.block], plan.evaluator(c),
                       held[c.block], [(plan.widths[(c.block, p)], plan.dtypes[(c.block, p)])
                                       for p in c.ports],
                       [readers.get((c.block, p), []) for p in c.ports])
                 for c in plan.schedule]
        updates = [(blk.update, inputs[name], plan.period[name])
                   for name, blk in blocks.items() if not is_noop(blk.update)]
        if held is inputs:
            return calls, updates, None
        copies = [(_hold, (held[name], inputs[name]), plan.period[name])
                  for name in blocks if inputs[name]]
        return calls, copies + updates, _JacobiStart(calls, copies)


def _hold(t: float, pair: tuple[dict[str, np.ndarray], dict[str, np.ndarray]]) -> None:
    """Jacobi: a block's held inputs take its drivers' outputs of this instant."""
    held, current = pair
    for name, arr in held.items():
        np.copyto(arr, current[name])


class _JacobiStart:
    """The jacobi run's t0: passes of every block's outputs on the held inputs, each
    followed by the copy of the drivers' outputs into them, until a pass changes no held
    input (bit for bit) or after one pass per output port plus one (the longest chain of
    feedthrough ports of a diagram without an algebraic loop settles by then)."""

    def __init__(self, calls: list[_Call],
                 copies: list[tuple[Callable[..., Any], Any, int]]) -> None:
        self.calls, self.pairs = calls, [pair for _, pair, _ in copies]
        self.passes = sum(len(c.ports) for c in calls) + 1

    def _snapshot(self) -> np.ndarray:
        arrays = [a for held, _ in self.pairs for a in held.values()]
        return np.concatenate(arrays) if arrays else np.empty(0)

    def __call__(self, t0: float) -> None:
        before = self._snapshot()
        for _ in range(self.passes):
            for call in self.calls:
                call.evaluate(t0)
            for pair in self.pairs:
                _hold(t0, pair)
            after = self._snapshot()
            if np.array_equal(before, after):
                return
            before = after


class _Call:
    """One entry of the schedule: the outputs of one block for some of its ports.

    Signals are passed by reference: at the first evaluation, each port's output array
    becomes the signal, put into the inputs of every block it drives and read by the log.
    A block that returns new arrays later has them copied into the first ones."""

    __slots__ = ("block", "ports", "period", "fn", "inputs", "widths", "readers", "wired")

    def __init__(self, block: str, ports: tuple[str, ...], period: int,
                 fn: Callable[[float, Mapping[str, np.ndarray]], Mapping[str, Any]],
                 inputs: dict[str, np.ndarray], widths: list[tuple[int, np.dtype]],
                 readers: list[list[tuple[dict[str, np.ndarray], str]]]) -> None:
        self.block, self.ports, self.period, self.fn = block, ports, period, fn
        self.inputs, self.widths, self.readers = inputs, widths, readers
        self.wired: list[tuple[str, np.ndarray]] = []  # (port, signal), once evaluated

    def evaluate(self, t: float) -> None:
        outs = self.fn(t, self.inputs)
        if not self.wired:
            self._wire(outs)
        for port, arr in self.wired:
            if outs[port] is not arr:
                np.copyto(arr, outs[port])

    def _wire(self, outs: Mapping[str, Any]) -> None:
        for port, (width, dtype), readers in zip(self.ports, self.widths, self.readers,
                                                 strict=True):
            arr = np.ascontiguousarray(outs[port], dtype=dtype)
            if arr.shape != (width,):
                raise ValueError(f"block {self.block!r}: output {port!r} has shape "
                                 f"{arr.shape}, declared width {width}")
            self.wired.append((port, arr))
            for inputs, name in readers:
                inputs[name] = arr


class _Log(LogBuffer):
    """The log buffer as the Python loop fills it, one row per step (the native engine
    fills the same buffer from C++)."""

    def __init__(self, plan: Plan, n_steps: int, t0: float, sink: LogSink | None) -> None:
        super().__init__(plan, n_steps, t0, sink)
        rows = self.rows.shape[0]
        # The row count at which the buffer is handed on (never, without a sink).
        self.full = rows - 1 if sink is not None else rows + 1
        self.n = 0  # rows of the buffer filled
        self.last_k = -1  # the last step logged
        self.signals: list[np.ndarray] = []  # the logged output arrays, in log order

    def attach(self, calls: list[_Call]) -> None:
        """Read the log from these calls' output arrays (all wired after step 0)."""
        wired = {(c.block, port): arr for c in calls for port, arr in c.wired}
        self.signals = [wired[key] for key in self.plan.log_ports] or [np.empty(0)]

    def record(self, k: int, t: float) -> None:
        """The row of step k (kept if k is a logged step); _NonFinite if it holds a NaN
        or an infinity."""
        logged = k % self.every == 0
        row = self.rows[self.n] if logged else self.scratch
        np.concatenate(self.signals, out=row)
        # One dot product flags NaN/inf (0.5 us); only an overflow of x.x above 1e308
        # could flag a finite row, so confirm before stopping.
        if not math.isfinite(np.dot(row, row)) and not np.isfinite(row).all():
            if logged:
                self.n += 1
            else:  # the failing instant stays in the partial log
                self._keep(t, row)
            raise _NonFinite(self.name_bad(row, t))
        if logged:
            self.n += 1
            self.last_k = k
            if self.n == self.full:
                self.flush(self.n)  # type: ignore[misc]
                self.n = 0

    def keep_failing_instant(self, k: int, t: float) -> str:
        """A block failed in step k (e.g. an FMU refusing a NaN input): log what the
        signals hold now, unless step k is logged already; returns the non-finite
        signal, named, or ""."""
        if not self.signals or self.last_k == k:
            return ""
        np.concatenate(self.signals, out=self.scratch)
        self._keep(t, self.scratch)
        return "" if np.isfinite(self.scratch.sum()) else self.name_bad(self.scratch, t)

    def _keep(self, t: float, row: np.ndarray) -> None:
        """Add the row of an instant that is not a logged sample (the spare row)."""
        self.times[self.n] = t
        self.rows[self.n] = row
        self.n += 1

    def finish(self) -> Result:
        return self.result(self.n)


class _NonFinite(RuntimeError):
    pass


def simulate(diagram: Diagram, t_end: float, step: float, *, t0: float = 0.0,
             log_every: int = 1, log: str | Sequence[str] = "all",
             progress: bool | None = None,
             on_step: Callable[[int, float], None] | None = None,
             engine: str = "auto", algorithm: str = "ordered") -> Result:
    """Run `diagram` from t0 to `t_end` with base step `step` (a one-call Master)."""
    return Master(diagram, step, log_every=log_every, log=log, progress=progress,
                  engine=engine, algorithm=algorithm).run(t_end, t0, on_step)
