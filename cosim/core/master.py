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

`Master._run` is that loop in plain Python, written to be read in one sitting: it is the
reference the native engine is tested against (issue 13), which carries the speed.
"""

from __future__ import annotations

import math
import numbers
import signal
import sys
import threading
import time as _time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from ..results.outputs import OutputError
from ..results.result import Result
from .diagram import Call, Diagram


class SimulationError(RuntimeError):
    """The run stopped: a failing block or a non-finite signal. `result` holds the log up
    to and including the failing instant."""

    def __init__(self, message: str, result: Result) -> None:
        super().__init__(message)
        self.result = result

    def __reduce__(self) -> tuple[Any, ...]:  # picklable: thesis workers send it back
        return (SimulationError, (str(self), self.result))


class SimulationInterrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT (Ctrl-C) or SIGTERM at a step boundary. `result` holds
    the log up to the last completed instant; `signum` is the signal. A KeyboardInterrupt,
    so code that does not know it stops as it would on Ctrl-C."""

    def __init__(self, message: str, result: Result, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.result = result
        self.signum = int(signum)

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "interrupted"

    def __reduce__(self) -> tuple[Any, ...]:
        return (SimulationInterrupted, (str(self), self.result, self.signum))


class LogSink(Protocol):
    """Where the master streams its log, `chunk_rows` samples at a time (cosim.result
    .ParquetLog): `open` gets the flat column names ("time" first), `write` a chunk of
    times (n,) and rows (n, columns), `close` returns the whole log as a Result, `abort`
    drops it after a write error."""

    chunk_rows: int

    def open(self, columns: list[str]) -> None: ...

    def write(self, times: np.ndarray, rows: np.ndarray) -> None: ...

    def close(self) -> Result: ...

    def abort(self) -> None: ...


# The run's failure and interrupt messages, shared by the Python master and the native engine
# (cosim/engine.py) so both word them identically.
def stopped_message(t: float, k: int, exc: BaseException) -> str:
    """A block raised (or a native kernel failed) at instant t, step k."""
    return f"run stopped at t = {t:.6g} s (step {k}): {type(exc).__name__}: {exc}"


def interrupted_message(signum: int, done: float, k: int, n_steps: int) -> str:
    """SIGINT/SIGTERM stopped the run at step k; `done` is the last logged instant."""
    return (f"interrupted by {signal.Signals(signum).name} at t = {done:.6g} s "
            f"(step {k} of {n_steps})")


def reset_error(name: str, t0: float, exc: BaseException) -> SimulationError:
    """Block `name` failed to reset at t0 (no log yet)."""
    return SimulationError(f"block {name!r} failed to reset at t0 = {t0:.6g} s: "
                           f"{type(exc).__name__}: {exc}", Result(np.empty(0), {}))


def name_bad(row: np.ndarray, log_ports: list[tuple[str, str]],
             offsets: dict[tuple[str, str], tuple[int, int]], t: float) -> str:
    """The first non-finite signal of a log row, named."""
    for key in log_ports:
        lo, hi = offsets[key]
        bad = np.flatnonzero(~np.isfinite(row[lo:hi]))
        if bad.size:
            return (f"signal {key[0]}.{key[1]}[{bad[0] + 1}] = {row[lo + bad[0]]} is not "
                    f"finite at t = {t:.6g} s (output of block {key[0]!r})")
    return f"non-finite signal at t = {t:.6g} s"


def _real(name: str, value: Any) -> float:
    """A finite real number, or a TypeError/ValueError naming the argument."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number (seconds), got {value!r} "
                        f"({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


class _StopFlag:
    """SIGINT/SIGTERM during a run: the first sets `signum` and the loop stops at the next
    step boundary; a second one interrupts at once (KeyboardInterrupt). Handlers are only
    installed in the main thread, and the previous ones are restored afterwards."""

    def __init__(self) -> None:
        self.signum = 0
        self.previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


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
    """Runs a diagram with base step `step`. `log_every`: keep every n-th sample.

    `engine`: "python" runs this module's loop (the reference); "native" runs the compiled
    engine (cosim/engine.py: the same schedule in C++, blocks without a native kernel
    called back in Python) or raises cosim.engine.EngineUnavailable saying why it cannot;
    "auto" (the default) runs native where it can and the Python loop otherwise: when the
    compiled module is missing, or when `run` gets an `on_step` callback (it may read the
    Python blocks' state, which natively run blocks do not keep up to date). The two
    engines give the same log (tests/test_native_engine.py); `Result.engine` says which
    ran ("native", "mixed" or "python")."""

    def __init__(self, diagram: Diagram, step: float, *, log_every: int = 1,
                 log: str | Sequence[str] = "all", progress: bool | None = None,
                 engine: str = "auto") -> None:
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
        if not diagram.blocks:
            raise ValueError("the diagram has no blocks")
        self.drivers = diagram.drivers()
        connected = set(self.drivers.values())
        outputs = [(b, p.name) for b, blk in diagram.blocks.items() for p in blk.output_ports]
        if log == "all":
            logged = set(outputs)
        elif log == "connected":
            logged = connected
        elif isinstance(log, str):
            raise ValueError(f"log must be 'all', 'connected' or a list of 'block.port' "
                             f"names, got {log!r}")
        else:
            extra = set()
            for ref in log:
                b, _, p = str(ref).partition(".")
                if (b, p) not in outputs:
                    raise ValueError(f"log: no output {ref!r} in the diagram")
                extra.add((b, p))
            logged = connected | extra
        self.logged = logged
        # Ports nobody reads and nobody logs are not evaluated, where a block can settle
        # ports one by one (an FMU's feedthrough outputs cost a dynamics evaluation).
        self.schedule = []
        for c in diagram.schedule():
            blk = diagram.blocks[c.block]
            ports = c.ports
            if hasattr(blk, "partial_outputs"):
                ports = tuple(p for p in ports if (c.block, p) in logged)
                if not ports:
                    continue
            self.schedule.append(Call(c.block, ports))
        for blk in diagram.blocks.values():
            if hasattr(blk, "validate_inputs"):
                # Widths are checked above and every signal's finiteness at every step.
                blk.validate_inputs = False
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
        # The log: every logged output port, in schedule order.
        self.log_ports = [(c.block, p) for c in self.schedule for p in c.ports
                          if (c.block, p) in self.logged]
        self.widths = {(b, p.name): p.width for b, blk in diagram.blocks.items()
                       for p in blk.output_ports}
        self.offsets: dict[tuple[str, str], tuple[int, int]] = {}
        total = 0
        for key in self.log_ports:
            self.offsets[key] = (total, total + self.widths[key])
            total += self.widths[key]
        self.log_width = total

    def log_columns(self) -> list[str]:
        """Flat names of the logged columns, "time" first (`block.port[i]`, 1-based)."""
        return ["time"] + [f"{b}.{p}[{i + 1}]" for b, p in self.log_ports
                           for i in range(self.widths[(b, p)])]

    def log_rows(self, t_end: float, t0: float = 0.0) -> int:
        """Samples a complete run from t0 to t_end logs."""
        return int(round((t_end - t0) / self.step)) // self.log_every + 1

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
        with _StopFlag() as stop, np.errstate(over="ignore"):
            if self.engine != "python":
                from .native_engine import EngineUnavailable, run_native

                try:
                    return run_native(self, t_end, t0, on_step, log_to, stop)
                except EngineUnavailable:
                    if self.engine == "native":
                        raise
            return self._run(t_end, t0, on_step, log_to, stop)

    def _run(self, t_end: float, t0: float, on_step: Callable[[int, float], None] | None,
             sink: LogSink | None, stop: _StopFlag) -> Result:
        """The reference loop (the native engine is tested against it). At every instant
        t_k = t0 + k H: (1) the outputs, in schedule order, of the blocks with a sample hit
        at t_k (the others hold theirs); (2) the log row, checked for NaN/inf; (3) each
        block with a sample hit at t_k advances its state to t_k + its period."""
        H = self.step
        n_steps = int(round((t_end - t0) / H))
        if n_steps < 1:
            raise ValueError(f"t_end {t_end} must be at least one step after t0 {t0}")
        if abs(n_steps * H - (t_end - t0)) > 1e-9 * max(1.0, abs(t_end - t0)):
            raise ValueError(f"t_end - t0 = {t_end - t0} s is not a whole number of base "
                             f"steps of {H} s")
        self._reset_blocks(t0)
        log = _Log(self, n_steps, t0, sink)
        calls, updates = self._calls()
        show = self.progress if self.progress is not None else (
            sys.stderr.isatty() and n_steps >= 20000)
        bar = _Progress(n_steps, "simulating") if show else None
        k, t = 0, t0
        interrupted = False
        try:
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
            result = log.finish()
            result.error = msg
            if bar is not None:
                sys.stderr.write("\n")
            raise SimulationError(msg, result) from (None if isinstance(exc, _NonFinite) else exc)
        result = log.finish()
        if interrupted:
            done = result.time[-1] if result.time.size else t0
            msg = interrupted_message(stop.signum, done, k, n_steps)
            result.error = msg
            if bar is not None:
                sys.stderr.write("\n")
            raise SimulationInterrupted(msg, result, stop.signum)
        return result

    def _reset_blocks(self, t0: float) -> None:
        """Give each block its own period (`bind_step`, where it has one) and reset it."""
        for name, blk in self.diagram.blocks.items():
            bind = getattr(blk, "bind_step", None)
            if bind is not None:
                bind(self.period[name] * self.step)
            try:
                blk.reset(t0)
            except Exception as exc:
                raise reset_error(name, t0, exc) from exc

    def _calls(self) -> tuple[list[_Call], list[tuple[Callable[..., Any], dict[str, Any], int]]]:
        """The schedule as `_Call`s, and the (update, inputs, period) of every block whose
        update does something. Each block has one input mapping; it holds zeros until the
        driver of each input first runs, then the driver's output array itself."""
        blocks = self.diagram.blocks
        inputs: dict[str, dict[str, np.ndarray]] = {
            name: {p.name: np.zeros(p.width) for p in blk.input_ports}
            for name, blk in blocks.items()
        }
        readers: dict[tuple[str, str], list[tuple[dict[str, np.ndarray], str]]] = {}
        for (db, dp), driver in self.drivers.items():
            readers.setdefault(driver, []).append((inputs[db], dp))
        calls = [_Call(c.block, c.ports, self.period[c.block],
                       _evaluator(blocks[c.block], c.ports), inputs[c.block],
                       [self.widths[(c.block, p)] for p in c.ports],
                       [readers.get((c.block, p), []) for p in c.ports])
                 for c in self.schedule]
        updates = [(blk.update, inputs[name], self.period[name])
                   for name, blk in blocks.items() if not _is_noop(blk.update)]
        return calls, updates

    def _finish(self, times: np.ndarray, log: np.ndarray, n: int, flush: _Flush | None,
                sink: LogSink | None) -> Result:
        """The log as a Result: the buffer itself, or the sink's after the last chunk."""
        if sink is None or flush is None:
            return self._result(times[:n], log[:n], self.log_ports, self.offsets)
        try:
            flush(n)
            return sink.close()
        except BaseException:
            sink.abort()
            raise

    @staticmethod
    def _result(times: np.ndarray, log: np.ndarray, log_ports: list[tuple[str, str]],
                offsets: dict[tuple[str, str], tuple[int, int]]) -> Result:
        signals = {f"{b}.{p}": log[:, offsets[(b, p)][0]:offsets[(b, p)][1]]
                   for b, p in log_ports}
        return Result(times, signals)


class _Call:
    """One entry of the schedule: the outputs of one block for some of its ports.

    Signals are passed by reference: at the first evaluation, each port's output array
    becomes the signal, put into the inputs of every block it drives and read by the log.
    A block that returns new arrays later has them copied into the first ones."""

    __slots__ = ("block", "ports", "period", "fn", "inputs", "widths", "readers", "wired")

    def __init__(self, block: str, ports: tuple[str, ...], period: int,
                 fn: Callable[[float, Mapping[str, np.ndarray]], Mapping[str, Any]],
                 inputs: dict[str, np.ndarray], widths: list[int],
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
        for port, width, readers in zip(self.ports, self.widths, self.readers, strict=True):
            arr = np.ascontiguousarray(outs[port], dtype=float)
            if arr.shape != (width,):
                raise ValueError(f"block {self.block!r}: output {port!r} has shape "
                                 f"{arr.shape}, declared width {width}")
            self.wired.append((port, arr))
            for inputs, name in readers:
                inputs[name] = arr


def _evaluator(block: Any, ports: tuple[str, ...]) -> Callable[..., Any]:
    """outputs(t, inputs) for these ports: the block's `outputs`, or, for a block that
    settles its ports one by one (an FMU's feedthrough outputs cost a dynamics
    evaluation), the call that settles these only."""
    partial = getattr(block, "partial_outputs", None)
    if partial is None or len(ports) == len(block.output_ports):
        return block.outputs
    if hasattr(block, "evaluator"):  # the same call, with the ports resolved once
        return block.evaluator(ports)
    return lambda t, inputs: partial(t, inputs, ports)


class _Log:
    """The log of one run: the whole log in memory, or one chunk that is handed to the
    sink whenever it fills (one allocation per run, none per step). One spare row: a
    failure between two logged samples keeps its instant."""

    def __init__(self, master: Master, n_steps: int, t0: float, sink: LogSink | None) -> None:
        self.master, self.sink, self.every = master, sink, master.log_every
        n_log = n_steps // self.every + 1
        rows = n_log + 1 if sink is None else max(1, min(int(sink.chunk_rows), n_log)) + 1
        self.rows = np.full((rows, master.log_width), np.nan)
        self.scratch = np.empty(master.log_width)  # the row of an instant not logged
        dt = master.step * self.every
        index = np.arange(rows, dtype=float)
        self.times = t0 + dt * index
        self.flush: _Flush | None = None
        if sink is not None:
            sink.open(master.log_columns())
            self.flush = _Flush(sink, self.rows, self.times, index, t0, dt)
        # The row count at which the buffer is handed on (never, without a sink).
        self.full = rows - 1 if sink is not None else rows + 1
        self.n = 0  # rows of the buffer filled
        self.last_k = -1  # the last step logged
        self.signals: list[np.ndarray] = []  # the logged output arrays, in log order

    def attach(self, calls: list[_Call]) -> None:
        """Read the log from these calls' output arrays (all wired after step 0)."""
        wired = {(c.block, port): arr for c in calls for port, arr in c.wired}
        self.signals = [wired[key] for key in self.master.log_ports] or [np.empty(0)]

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
            raise _NonFinite(self._name_bad(row, t))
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
        return "" if np.isfinite(self.scratch.sum()) else self._name_bad(self.scratch, t)

    def _keep(self, t: float, row: np.ndarray) -> None:
        """Add the row of an instant that is not a logged sample (the spare row)."""
        self.times[self.n] = t
        self.rows[self.n] = row
        self.n += 1

    def _name_bad(self, row: np.ndarray, t: float) -> str:
        return name_bad(row, self.master.log_ports, self.master.offsets, t)

    def finish(self) -> Result:
        return self.master._finish(self.times, self.rows, self.n, self.flush, self.sink)

    def abort(self) -> None:
        if self.sink is not None:
            self.sink.abort()


class _Flush:
    """Hands the filled part of the log buffer to the sink, with the times of those rows
    (t0 + dt * index, the same values as an in-memory log), and moves the index on."""

    def __init__(self, sink: LogSink, log: np.ndarray, times: np.ndarray, index: np.ndarray,
                 t0: float, dt: float) -> None:
        self.sink, self.log, self.times, self.index = sink, log, times, index
        self.t0, self.dt = t0, dt

    def __call__(self, n: int) -> None:
        if n:
            self.sink.write(self.times[:n], self.log[:n])
        self.index += n
        np.multiply(self.index, self.dt, out=self.times)
        self.times += self.t0


class _NonFinite(RuntimeError):
    pass


def _noop(self: Any, t: float, inputs: Any) -> None:
    return None


def _is_noop(method: Any) -> bool:
    """True for an update() whose body is empty (`pass` or `return None`): blocks whose
    update does nothing are not called at all."""
    code = getattr(getattr(method, "__func__", method), "__code__", None)
    return code is not None and code.co_code == _noop.__code__.co_code and \
        code.co_consts[-1:] == (None,) and len(code.co_names) == 0


def simulate(diagram: Diagram, t_end: float, step: float, *, t0: float = 0.0,
             log_every: int = 1, log: str | Sequence[str] = "all",
             progress: bool | None = None,
             on_step: Callable[[int, float], None] | None = None,
             engine: str = "auto") -> Result:
    """Run `diagram` from t0 to `t_end` with base step `step` (a one-call Master)."""
    return Master(diagram, step, log_every=log_every, log=log, progress=progress,
                  engine=engine).run(t_end, t0, on_step)
