"""What a run is made of, for both engines: how it fails and is interrupted (the errors and
their messages), the stop flag and the progress bar, the span check, the no-op update test
and the log buffer with its hand-over to a LogSink.

The Python master (master.py) and the native engine (native_engine.py) both take these from
here, so the two word every message alike and fill the same log the same way; neither
imports the other's module.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from ..results.result import Result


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
    drops it after a write error. `dtypes`: the columns of another type than float64
    (their values in the float64 rows are exact), by name."""

    chunk_rows: int

    def open(self, columns: list[str], dtypes: Mapping[str, np.dtype] | None = None
             ) -> None: ...

    def write(self, times: np.ndarray, rows: np.ndarray) -> None: ...

    def close(self) -> Result: ...

    def abort(self) -> None: ...


# ---------------------------------------------------------------- messages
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


def failure(msg: str, result: Result, bar: Progress | None) -> SimulationError:
    """The run stopped by a failing block or a non-finite signal: the partial log marked
    with the message, the progress bar's line ended."""
    result.error = msg
    end_line(bar)
    return SimulationError(msg, result)


def interruption(stop: StopFlag, result: Result, t0: float, k: int, n_steps: int,
                 bar: Progress | None) -> SimulationInterrupted:
    """The run stopped by `stop`'s signal after step k: the partial log marked with the
    message, the progress bar's line ended."""
    done = result.time[-1] if result.time.size else t0
    msg = interrupted_message(stop.signum, done, k, n_steps)
    result.error = msg
    end_line(bar)
    return SimulationInterrupted(msg, result, stop.signum)


# ---------------------------------------------------------------- the run's frame
def check_span(step: float, t_end: float, t0: float) -> int:
    """The number of base steps from t0 to t_end: a whole number, at least one."""
    n_steps = int(round((t_end - t0) / step))
    if n_steps < 1:
        raise ValueError(f"t_end {t_end} must be at least one step after t0 {t0}")
    if abs(n_steps * step - (t_end - t0)) > 1e-9 * max(1.0, abs(t_end - t0)):
        raise ValueError(f"t_end - t0 = {t_end - t0} s is not a whole number of base "
                         f"steps of {step} s")
    return n_steps


def _noop(self: Any, t: float, inputs: Any) -> None:
    return None


def is_noop(method: Any) -> bool:
    """True for an update() whose body is empty (`pass`, a docstring, `return None`):
    blocks whose update does nothing are not called at all (calling it would change
    nothing)."""
    code = getattr(getattr(method, "__func__", method), "__code__", None)
    return code is not None and code.co_code == _noop.__code__.co_code and \
        code.co_consts[-1:] == (None,) and len(code.co_names) == 0


class StopFlag:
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

    def __enter__(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


class Progress:
    """A run's progress bar: tqdm on stderr (the bar of the studies and sweeps too), moved
    at most every 1 % of the steps, so the step loop pays one comparison a step."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.next = total, 0
        self.bar = tqdm_bar(total, label, "step")

    def __call__(self, k: int) -> None:
        if k < self.next:
            return
        self.next = k + max(1, self.total // 100)
        self.bar.update(min(k, self.total) - self.bar.n)
        if k >= self.total:
            self.close()

    def close(self) -> None:
        """End the bar's line (idempotent)."""
        self.bar.close()


def tqdm_bar(total: int, label: str, unit: str) -> Any:
    """The one progress bar of soacosim: tqdm on stderr, `total` units of `unit`. Whether
    to show one is the caller's rule (progress_bar's for a run; a study's on a terminal)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit=unit, file=sys.stderr, dynamic_ncols=True)


def progress_bar(setting: bool | None, n_steps: int) -> Progress | None:
    """The bar of a run of n_steps: as `setting` says, or (None) on a terminal for a long
    run."""
    show = setting if setting is not None else (sys.stderr.isatty() and n_steps >= 20000)
    return Progress(n_steps, "simulating") if show else None


def end_line(bar: Progress | None) -> None:
    """End the bar's line before a run's error is shown."""
    if bar is not None:
        bar.close()


# ---------------------------------------------------------------- the log
class LogLayout(Protocol):
    """The shape of a run's log (a Plan has it): the base step, every how many steps a row
    is kept, the logged (block, port) pairs with their (lo, hi) columns of a row of
    `log_width` values, and the flat column names."""

    step: float
    log_every: int
    log_width: int
    log_ports: list[tuple[str, str]]
    offsets: dict[tuple[str, str], tuple[int, int]]
    dtypes: dict[tuple[str, str], np.dtype]

    def log_columns(self) -> list[str]: ...

    def log_dtypes(self) -> dict[str, np.dtype]: ...


class LogBuffer:
    """The log of one run: the whole log in memory, or one chunk that is handed to the
    sink whenever it fills (one allocation per run, none per step). One spare row: a
    failure between two logged samples keeps its instant.

    `rows` (rows, columns) and `times` are the buffer, `scratch` the row of an instant
    that is not logged; `flush(n)` hands the first n rows to the sink (None without one)."""

    def __init__(self, plan: LogLayout, n_steps: int, t0: float, sink: LogSink | None
                 ) -> None:
        self.plan, self.sink, self.every = plan, sink, plan.log_every
        n_log = n_steps // self.every + 1
        rows = n_log + 1 if sink is None else max(1, min(int(sink.chunk_rows), n_log)) + 1
        self.rows = np.full((rows, plan.log_width), np.nan)
        self.scratch = np.empty(plan.log_width)
        dt = plan.step * self.every
        index = np.arange(rows, dtype=float)
        self.times = t0 + dt * index
        self.flush: Flush | None = None
        if sink is not None:
            sink.open(plan.log_columns(), plan.log_dtypes())
            self.flush = Flush(sink, self.rows, self.times, index, t0, dt)

    def name_bad(self, row: np.ndarray, t: float) -> str:
        return name_bad(row, self.plan.log_ports, self.plan.offsets, t)

    def result(self, n: int) -> Result:
        """The log of the first n rows as a Result: the buffer itself, or the sink's after
        the last chunk."""
        if self.flush is None:
            times, log, offsets = self.times[:n], self.rows[:n], self.plan.offsets
            dtypes = self.plan.dtypes
            # float64 signals are views of the buffer; an Integer or Boolean port's is a
            # copy in its own type (exact: the buffer holds its values as float64).
            return Result(times, {f"{b}.{p}": _typed(log[:, offsets[(b, p)][0]:
                                                         offsets[(b, p)][1]], dtypes[(b, p)])
                                  for b, p in self.plan.log_ports})
        try:
            self.flush(n)
            return self.sink.close()  # type: ignore[union-attr]
        except BaseException:
            self.sink.abort()  # type: ignore[union-attr]
            raise

    def abort(self) -> None:
        if self.sink is not None:
            self.sink.abort()


def _typed(columns: np.ndarray, dtype: np.dtype) -> np.ndarray:
    return columns if dtype == np.float64 else columns.astype(dtype)


class Flush:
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
