"""The native engine of cosim.Master: the master's schedule run in C++.

`run_native(plan, ...)` compiles a Plan (plan.py: the schedule with partial-port calls,
block periods, drivers, logged ports) into a `cosim.core._engine.Engine`:

- one signal buffer per output port: a slice of one numpy arena, or for an FMU the FMU
  block's own output buffer (so fmi2GetReal writes where FMUBlock writes);
- per block a kernel: the FMU through its FMI C API (the entry points of the FMUBlock's
  FMI adapter and its instance, `FMUBlock.native_plan`), a native kernel from
  `cosim.native_kernels.kernel_for`, or else the Python block itself, called back from C++
  with numpy views of the engine's buffers as its inputs (a "mixed" run; with no such
  block the run is "native");
- the log written by C++ straight into the preallocated numpy log buffer, in chunks of
  steps: between chunks Python looks at the SIGINT/SIGTERM flag, hands a full buffer to the
  LogSink and redraws the progress bar.

The rules are the Python master's (master.py), which stays the reference: the same
instants t0 + k H, zero-order hold between a slow block's hits, the non-finite check of
every log row naming the first bad signal, a failing block's message and partial log, the
interrupt at a step boundary, all taken from run.py as the Python master takes them;
tests/test_native_engine.py checks both engines against each other on every shipped
scenario. The GIL is released while a chunk runs when no Python callback is in the plan.

A native kernel's failure message (`last_error`) is shown after the name of the exception
the Python block raises: FMUError for the FMU, ValueError for the shipped controller blocks,
RuntimeError for a user's kernel (cosim.NativeBlock).
"""

from __future__ import annotations

import re
import signal
from collections.abc import Callable
from typing import Any

import numpy as np

from ..results.outputs import OutputError
from ..results.result import Result
from .fmu_block import FMUBlock, FMUError
from .plan import Plan
from .protocol import dtype_of, member, replaced_on_instance
from .run import (
    LogBuffer,
    LogSink,
    Progress,
    StopFlag,
    check_span,
    failure,
    interruption,
    is_noop,
    progress_bar,
    reset_error,
    stopped_message,
)

# Steps per chunk: between chunks Python sees a Ctrl-C (native runs hold no GIL while a
# chunk runs) and redraws the progress bar; ~10 ms of a native CTC run.
CHUNK_STEPS = 2048


class EngineUnavailable(RuntimeError):
    """The native engine cannot run this (the message says why); Master(engine="auto")
    then runs the Python master."""


def _engine_module() -> Any:
    try:
        from . import _engine
    except ImportError as exc:
        raise EngineUnavailable(f"the native engine module cosim.core._engine is not built "
                                f"({exc}); reinstall the package (pip install .) or use "
                                f"engine='python'") from exc
    return _engine


def _native_kernels() -> tuple[Callable[..., Any], Callable[..., None]]:
    """cosim.native_kernels' kernel_for and sync_back (no native controller kernels where
    that module is absent: those blocks are called back)."""
    try:
        from .native_kernels import kernel_for, sync_back
    except ImportError:
        def kernel_for(block: Any, period: float) -> None:
            return None

        def sync_back(block: Any, kernel: Any) -> None:
            return None
    return kernel_for, sync_back


def available() -> bool:
    """True when the compiled engine module is importable."""
    try:
        _engine_module()
    except EngineUnavailable:
        return False
    return True


def _as_output(block: str, port: str, arr: Any, width: int) -> np.ndarray:
    """A block's first returned array of an output port, as the Python master binds it."""
    out = np.ascontiguousarray(arr, dtype=float)
    if out.shape != (width,):
        raise ValueError(f"block {block!r}: output {port!r} has shape {out.shape}, "
                         f"declared width {width}")
    return out


def run_native(plan: Plan, t_end: float, t0: float,
               on_step: Callable[[int, float], None] | None, sink: LogSink | None,
               stop: StopFlag, *, engine: str = "auto", progress: bool | None = None
               ) -> Result:
    """Run `plan` from t0 to t_end in the native engine; the same Result (and the same
    SimulationError / SimulationInterrupted) as the Python master, with `result.engine`
    "native" or "mixed". Raises EngineUnavailable when the engine cannot run it: the
    compiled module is missing; with engine="auto", an `on_step` callback is given (it may
    read the Python blocks' state, which natively run blocks do not keep up to date, so
    auto leaves such runs to the Python master); the plan's algorithm is not "ordered"; or
    a kernel has another ABI version (found
    after the blocks' reset, so the Python master resets them again). `progress`: the
    Master's setting for the progress bar."""
    for name, blk in plan.blocks.items():
        for p in (*blk.input_ports, *blk.output_ports):
            if dtype_of(p) != np.float64:
                # The compiled engine's signals and log row are float64 arrays.
                raise EngineUnavailable(
                    f"block {name!r}: port {p.name!r} is {dtype_of(p)}; the native engine "
                    "exchanges float64 signals only; use engine='auto' or 'python' (the "
                    "Python master runs it)")
    if plan.algorithm != "ordered":
        # The compiled engine knows one exchange of signals, the ordered schedule's by
        # reference; jacobi's held inputs exist in the Python master only.
        raise EngineUnavailable(f"the native engine runs the 'ordered' algorithm only, not "
                                f"algorithm={plan.algorithm!r}; use engine='auto' or "
                                f"'python' (the Python master runs it)")
    mod = _engine_module()
    if on_step is not None and engine == "auto":
        raise EngineUnavailable("on_step is given (it may read the Python blocks' state)")
    n_steps = check_span(plan.step, t_end, t0)
    return _NativeRun(mod, plan, n_steps, t0, on_step, sink, stop, progress).run()


def _runs_as_fmu_kernel(blk: Any) -> bool:
    """An FMUBlock as its class defines it (not a subclass, no method replaced on the
    instance): the FMU kernel makes exactly the calls its methods would."""
    return type(blk) is FMUBlock and not replaced_on_instance(blk)


class _NativeRun:
    def __init__(self, mod: Any, plan: Plan, n_steps: int, t0: float,
                 on_step: Callable[[int, float], None] | None, sink: LogSink | None,
                 stop: StopFlag, progress: bool | None) -> None:
        self.mod, self.plan, self.n_steps, self.t0 = mod, plan, n_steps, t0
        self.on_step, self.sink, self.stop, self.progress = on_step, sink, stop, progress
        self.eng: Any = None  # the compiled Engine, once the plan is in it
        self.kernels: dict[str, Any] = {}  # per block: its kernel or None, once compiled
        self.fmu_blocks: set[str] = set()  # the blocks run by an FMU kernel
        self.ran = False  # from then on the FMU kernels hold the FMUs' state

    # ------------------------------------------------------------------ compile
    def _kernels(self) -> dict[str, Any]:
        """Per block: an FMU kernel, a native kernel, or None (called back)."""
        plan = self.plan
        kernel_for, self.sync_back = _native_kernels()
        kernels: dict[str, Any] = {}
        for name, blk in plan.blocks.items():
            if _runs_as_fmu_kernel(blk):
                kernels[name] = self._fmu_kernel(name, blk)
                self.fmu_blocks.add(name)
            else:
                kernels[name] = kernel_for(blk, plan.period[name] * plan.step)
            k = kernels[name]
            if k is not None and self.mod.kernel_abi(k) != self.mod.KERNEL_ABI:
                raise EngineUnavailable(
                    f"block {name!r}: its native kernel has ABI version "
                    f"{self.mod.kernel_abi(k)}, the engine {self.mod.KERNEL_ABI}")
        return kernels

    def _fmu_kernel(self, name: str, blk: FMUBlock) -> Any:
        plan = blk.native_plan()
        masks = []
        idx = {p.name: j for j, p in enumerate(blk.output_ports)}
        for c in self.plan.schedule:
            if c.block != name:
                continue
            mask = sum(1 << idx[p] for p in c.ports)
            masks.append((mask, *blk.native_call(c.ports)))
        return self.mod.fmu_kernel(
            plan["fmi"], f"block {name!r}: ", plan["component"], plan["set"], plan["get"],
            plan["step"], plan["step_size"], plan["in_vr"], plan["in_width"],
            [p.name for p in blk.input_ports], plan["out_vr"], plan["out_buf"], masks, blk)

    def _signals(self, eng: Any) -> dict[tuple[str, str], np.ndarray]:
        """One buffer per output port, added to the engine: an FMU's ports are views of its
        output buffer, the others slices of one zeroed arena (a consumer reads zeros before
        its driver's first hit, as the Python master's initial inputs)."""
        blocks = self.plan.blocks
        arena_width = sum(p.width for name, blk in blocks.items()
                          if name not in self.fmu_blocks for p in blk.output_ports)
        arena = np.zeros(arena_width)
        self.arena = arena
        signals: dict[tuple[str, str], np.ndarray] = {}
        self.sig_index: dict[tuple[str, str], int] = {}
        at = 0
        for name, blk in blocks.items():
            fmu_out = blk.native_plan()["outputs"] if name in self.fmu_blocks else None
            for p in blk.output_ports:
                if fmu_out is not None:
                    arr = fmu_out[p.name]
                else:
                    arr = arena[at:at + p.width]
                    at += p.width
                signals[(name, p.name)] = arr
                self.sig_index[(name, p.name)] = eng.add_signal(arr, arr, f"{name}.{p.name}")
        return signals

    def _compile(self, kernels: dict[str, Any]) -> None:
        plan, mod = self.plan, self.mod
        blocks = plan.blocks
        eng = mod.Engine(self.t0, plan.step, self.n_steps, plan.log_every)
        signals = self._signals(eng)
        sig_index, drivers = self.sig_index, plan.drivers
        self.engine_kind = "native"
        block_index: dict[str, int] = {}
        for name, blk in blocks.items():
            ins = [sig_index[drivers[(name, p.name)]] for p in blk.input_ports]
            outs = [sig_index[(name, p.name)] for p in blk.output_ports]
            k = kernels[name]
            if k is not None:
                block_index[name] = eng.add_kernel_block(k, ins, outs)
            else:
                self.engine_kind = "mixed"
                inputs = {p.name: signals[drivers[(name, p.name)]] for p in blk.input_ports}
                update = None if is_noop(blk.update) else blk.update
                block_index[name] = eng.add_python_block(
                    name, inputs, update, _as_output, [p.name for p in blk.output_ports], outs)
        for c in plan.schedule:
            idx = {p.name: j for j, p in enumerate(blocks[c.block].output_ports)}
            if kernels[c.block] is not None:
                # A block without partial_outputs computes all its ports at every call
                # (the Python master calls its outputs()); with it, only the call's ports.
                ports = c.ports if plan.settles_by_port(c.block) else tuple(idx)
                mask = sum(1 << idx[p] for p in ports)
                eng.add_call(block_index[c.block], plan.period[c.block], mask, None, [])
                continue
            eng.add_call(block_index[c.block], plan.period[c.block], 0, plan.evaluator(c),
                         [idx[p] for p in c.ports])
        for name in blocks:
            if kernels[name] is None and is_noop(blocks[name].update):
                continue
            eng.add_update(block_index[name], plan.period[name])
        if self.on_step is not None:
            eng.set_on_step(self.on_step)
        eng.set_stop(self.stop)
        self.eng, self.kernels, self.block_index = eng, kernels, block_index

    # ------------------------------------------------------------------ run
    def run(self) -> Result:
        self.plan.reset_blocks(self.t0)  # the Python master's: bind_step and reset, its message
        kernels = self._kernels()
        try:
            self._compile(kernels)
            self._reset_kernels()
            self.ran = True
            return self._loop()
        finally:
            if self.eng is not None:
                self.eng.close()
            self._sync_back()

    def _reset_kernels(self) -> None:
        """reset(t0) of the native kernels that no block reset already (the FMUs were reset
        by their blocks, a NativeBlock resets its own kernel)."""
        for name, blk in self.plan.blocks.items():
            kernel = self.kernels[name]
            if kernel is None or name in self.fmu_blocks or kernel is member(blk, "kernel"):
                continue
            msg = self.eng.reset_kernel(self.block_index[name], self.t0)
            if msg is not None:
                exc = _kernel_error(kernel, msg)
                raise reset_error(name, self.t0, exc) from exc

    def _sync_back(self) -> None:
        for name, blk in self.plan.blocks.items():
            k = self.kernels.get(name)
            if k is None:
                continue
            if name in self.fmu_blocks:
                if self.ran:  # else never stepped: the block's own state (t0) stands
                    blk.native_ran(*self.mod.fmu_state(k))
            else:
                self.sync_back(blk, k)

    def _loop(self) -> Result:
        """Chunks of steps until the run is done, stopped or fails; between chunks the
        stop flag, the sink and the progress bar."""
        sink, stop, eng, mod = self.sink, self.stop, self.eng, self.mod
        # The log buffer, as the Python master's: the whole log, or one chunk handed to
        # the sink whenever it fills; one spare row for a failing instant between samples.
        log = LogBuffer(self.plan, self.n_steps, self.t0, sink)
        eng.set_log(log.rows, log.scratch, [self.sig_index[key] for key in self.plan.log_ports])
        if sink is not None:
            eng.set_sink_rows(log.rows.shape[0] - 1)
        bar = progress_bar(self.progress, self.n_steps)
        chunk = 1 if self.on_step is not None else CHUNK_STEPS
        interrupted = False
        k = 0
        try:
            while True:
                if stop.signum:
                    interrupted = True
                    k = eng.k
                    break
                status = eng.run(chunk)
                k = eng.k
                if status == mod.FULL:
                    log.flush(eng.n_logged)  # type: ignore[misc]
                    eng.n_logged = 0
                if bar is not None:
                    bar(max(k - 1, 0))  # the last completed step
                if status in (mod.CHUNK, mod.FULL):
                    continue
                if status == mod.DONE:
                    break
                interrupted = True
                if status != mod.STOPPED:  # a failure: raises, unless it was a Ctrl-C
                    k = self._failure(status, log, bar)
                break
        except OutputError:  # the log cannot be written: that is the error, not the run
            if sink is not None:
                sink.abort()
            raise
        except KeyboardInterrupt:  # a second Ctrl-C between chunks
            stop.signum = stop.signum or signal.SIGINT
            interrupted = True
            k = eng.k
        result = self._result(log)
        if interrupted:
            raise interruption(stop, result, self.t0, k, self.n_steps, bar)
        return result

    def _failure(self, status: int, log: LogBuffer, bar: Progress | None) -> int:
        """The run stopped in a step: SimulationError with the Python master's message and
        partial log; or, where a Ctrl-C stopped a Python block, the step to report as
        interrupted."""
        eng, every = self.eng, self.plan.log_every
        step, phase, blk_i, message, exc = eng.failure()
        t = self.t0 + step * self.plan.step
        n_logged = eng.n_logged
        if status == self.mod.NONFINITE:
            if step % every:
                log.times[n_logged - 1] = t
            msg = log.name_bad(log.rows[n_logged - 1], t)
            cause = None
        else:
            if isinstance(exc, KeyboardInterrupt):
                self.stop.signum = self.stop.signum or signal.SIGINT
                return step
            if exc is not None and not isinstance(exc, Exception):
                raise exc
            if exc is None:
                name = self._block_name(blk_i)
                exc = _kernel_error(self.kernels[name], message, self.plan.blocks[name])
            msg = stopped_message(t, step, exc)
            cause = exc
            # A block failed mid-instant: log what the signals hold now (the Python
            # master's rule: not before the first instant is complete, and not twice
            # for a logged instant), and name a non-finite one as the cause.
            mid = step > 0 if phase <= 0 else step % every != 0
            if mid:
                eng.capture_row(n_logged)
                log.times[n_logged] = t
                eng.n_logged = n_logged + 1
                if not np.isfinite(log.rows[n_logged].sum()):
                    msg = f"{log.name_bad(log.rows[n_logged], t)}; {msg}"
        raise failure(msg, self._result(log), bar) from cause

    def _block_name(self, i: int) -> str:
        return next(n for n, j in self.block_index.items() if j == i)

    def _result(self, log: LogBuffer) -> Result:
        """The log as a Result (the buffer itself, or the sink's after the last chunk),
        marked with the engine that ran."""
        res = log.result(self.eng.n_logged)
        res.engine = self.engine_kind
        return res


_FMU_FAILED = re.compile(r"^block '.*': (\S+) failed with status (\d+) at t = (\S+) s$")


def _kernel_error(kernel: Any, message: str, block: Any) -> Exception:
    """A native kernel's failure as the exception its Python block raises: FMUBlock an
    FMUError (quoting what the FMU logged, as the block's own call would), the shipped
    controller blocks a ValueError (controllers/_ports.py), a user's kernel
    (cosim.NativeBlock, kind "user:...") a RuntimeError."""
    kind = _engine_module().kernel_kind(kernel)
    if kind in ("fmu2", "fmu3"):
        m = _FMU_FAILED.match(message)
        if m and isinstance(block, FMUBlock):
            return block.fmi.failure(m.group(1), int(m.group(2)), float(m.group(3)))
        return FMUError(message)
    if kind.startswith("user:"):
        return RuntimeError(message)
    return ValueError(message)
