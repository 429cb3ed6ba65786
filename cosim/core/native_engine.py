"""The native engine of cosim.Master (issue 13): the master's schedule run in C++.

`run_native(master, ...)` compiles a Master (its schedule with partial-port calls, block
periods, drivers, logged ports) into a `cosim.core._engine.Engine`:

- one signal buffer per output port: a slice of one numpy arena, or for an FMU the FMU
  block's own output buffer (so fmi2GetReal writes where FMUBlock writes);
- per block a kernel: the FMU through its FMI C API (the FMUBlock's loaded binary and
  instance, `FMUBlock.native_plan`), a native kernel from `cosim.native_kernels.kernel_for`,
  or else the Python block itself, called back from C++ with numpy views of the engine's
  buffers as its inputs (a "mixed" run; with no such block the run is "native");
- the log written by C++ straight into the preallocated numpy log buffer, in chunks of
  steps: between chunks Python looks at the SIGINT/SIGTERM flag, hands a full buffer to the
  LogSink and redraws the progress bar.

The rules are the Python master's (cosim/master.py), which stays the reference: the same
instants t0 + k H, zero-order hold between a slow block's hits, the non-finite check of
every log row naming the first bad signal, a failing block's message and partial log, the
interrupt at a step boundary; tests/test_native_engine.py checks both engines against each
other on every shipped scenario. The GIL is released while a chunk runs when no Python
callback is in the plan.

A native kernel's failure message (`last_error`) is shown after the name of the exception
the Python block raises: FMUError for the FMU, ValueError for the shipped controller blocks,
RuntimeError for a user's kernel (cosim.NativeBlock).
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from ..results.outputs import OutputError
from ..results.result import Result
from .fmu_block import FMUBlock, FMUError

if TYPE_CHECKING:
    from .master import LogSink, Master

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


def _is_noop(method: Any) -> bool:
    """An update() whose body is empty (`pass`, a docstring, `return None`) need not be
    called (calling it would change nothing)."""
    code = getattr(getattr(method, "__func__", method), "__code__", None)
    return code is not None and code.co_code == _noop.__code__.co_code and \
        code.co_consts[-1:] == (None,) and len(code.co_names) == 0


def _noop(self: Any, t: float, inputs: Any) -> None:
    return None


class _PortsCall:
    """evaluate(t, inputs) for a block whose ports are settled in several schedule calls."""

    __slots__ = ("fn", "ports")

    def __init__(self, fn: Callable[..., Any], ports: tuple[str, ...]) -> None:
        self.fn, self.ports = fn, ports

    def __call__(self, t: float, inputs: Mapping[str, np.ndarray]) -> Any:
        return self.fn(t, inputs, self.ports)


def _check_span(master: Master, t_end: float, t0: float) -> int:
    H = master.step
    n_steps = int(round((t_end - t0) / H))
    if n_steps < 1:
        raise ValueError(f"t_end {t_end} must be at least one step after t0 {t0}")
    if abs(n_steps * H - (t_end - t0)) > 1e-9 * max(1.0, abs(t_end - t0)):
        raise ValueError(f"t_end - t0 = {t_end - t0} s is not a whole number of base "
                         f"steps of {H} s")
    return n_steps


def run_native(master: Master, t_end: float, t0: float,
               on_step: Callable[[int, float], None] | None, sink: LogSink | None,
               stop: Any) -> Result:
    """Run `master` from t0 to t_end in the native engine; the same Result (and the same
    SimulationError / SimulationInterrupted) as the Python master, with `result.engine`
    "native" or "mixed". Raises EngineUnavailable when the engine cannot run it: the
    compiled module is missing; with engine="auto", an `on_step` callback is given (it may
    read the Python blocks' state, which natively run blocks do not keep up to date, so
    auto leaves such runs to the Python master); or a kernel has another ABI version (found
    after the blocks' reset, so the Python master resets them again)."""
    mod = _engine_module()
    if on_step is not None and getattr(master, "engine", "auto") == "auto":
        raise EngineUnavailable("on_step is given (it may read the Python blocks' state)")
    n_steps = _check_span(master, t_end, t0)
    return _NativeRun(mod, master, n_steps, t0, on_step, sink, stop).run()


class _NativeRun:
    def __init__(self, mod: Any, master: Master, n_steps: int, t0: float,
                 on_step: Callable[[int, float], None] | None, sink: LogSink | None,
                 stop: Any) -> None:
        self.mod, self.master, self.n_steps, self.t0 = mod, master, n_steps, t0
        self.on_step, self.sink, self.stop = on_step, sink, stop

    # ------------------------------------------------------------------ compile
    def _kernels(self) -> dict[str, Any]:
        """Per block: an FMU kernel, a native kernel, or None (called back)."""
        m = self.master
        kernel_for, self.sync_back = _native_kernels()
        kernels: dict[str, Any] = {}
        for name, blk in m.diagram.blocks.items():
            if _plain_fmu_block(blk):
                kernels[name] = self._fmu_kernel(name, blk)
            else:
                kernels[name] = kernel_for(blk, m.period[name] * m.step)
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
        for c in self.master.schedule:
            if c.block != name:
                continue
            mask = sum(1 << idx[p] for p in c.ports)
            masks.append((mask, *blk.native_call(c.ports)))
        return self.mod.fmu_kernel(
            plan["fmi"], f"block {name!r}: ", plan["component"], plan["set"], plan["get"],
            plan["step"], plan["step_size"], plan["in_vr"], plan["in_width"],
            [p.name for p in blk.input_ports], plan["out_vr"], plan["out_buf"], masks, blk)

    def _compile(self, kernels: dict[str, Any]) -> None:
        m, mod = self.master, self.mod
        blocks = m.diagram.blocks
        H = m.step
        eng = mod.Engine(self.t0, H, self.n_steps, m.log_every)
        # Signal buffers: an FMU's ports are views of its output buffer, the others slices
        # of one zeroed arena (a consumer reads zeros before its driver's first hit, as
        # the Python master's initial inputs).
        arena_width = sum(p.width for name, blk in blocks.items()
                          if not _is_fmu_kernel(kernels[name]) for p in blk.output_ports)
        arena = np.zeros(arena_width)
        self.arena = arena
        signals: dict[tuple[str, str], np.ndarray] = {}
        sig_index: dict[tuple[str, str], int] = {}
        at = 0
        for name, blk in blocks.items():
            fmu_out = blk.native_plan()["outputs"] if _is_fmu_kernel(kernels[name]) else None
            for p in blk.output_ports:
                if fmu_out is not None:
                    arr = fmu_out[p.name]
                else:
                    arr = arena[at:at + p.width]
                    at += p.width
                signals[(name, p.name)] = arr
                sig_index[(name, p.name)] = eng.add_signal(arr, arr, f"{name}.{p.name}")
        drivers = m.drivers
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
                update = None if _is_noop(blk.update) else blk.update
                block_index[name] = eng.add_python_block(
                    name, inputs, update, _as_output, [p.name for p in blk.output_ports], outs)
        for c in m.schedule:
            blk = blocks[c.block]
            idx = {p.name: j for j, p in enumerate(blk.output_ports)}
            partial = getattr(blk, "partial_outputs", None)
            k = kernels[c.block]
            if k is not None:
                # A block without partial_outputs computes all its ports at every call
                # (the Python master calls its outputs()); with it, only the call's ports.
                ports = c.ports if partial is not None else tuple(idx)
                mask = sum(1 << idx[p] for p in ports)
                eng.add_call(block_index[c.block], m.period[c.block], mask, None, [])
                continue
            if partial is None or len(c.ports) == len(blk.output_ports):
                fn = blk.outputs
            elif hasattr(blk, "evaluator"):
                fn = blk.evaluator(c.ports)
            else:
                fn = _PortsCall(partial, c.ports)
            eng.add_call(block_index[c.block], m.period[c.block], 0, fn,
                         [idx[p] for p in c.ports])
        for name in blocks:
            k = kernels[name]
            if k is None and _is_noop(blocks[name].update):
                continue
            eng.add_update(block_index[name], m.period[name])
        if self.on_step is not None:
            eng.set_on_step(self.on_step)
        eng.set_stop(self.stop)
        self.eng, self.kernels, self.block_index = eng, kernels, block_index
        self.sig_index = sig_index

    # ------------------------------------------------------------------ run
    def run(self) -> Result:
        from .master import SimulationError, SimulationInterrupted, _Progress, reset_error

        m = self.master
        m._reset_blocks(self.t0)  # the Python master's: bind_step and reset, its message
        kernels = self._kernels()
        try:
            self._compile(kernels)
            for name, blk in m.diagram.blocks.items():
                if kernels[name] is None or _is_fmu_kernel(kernels[name]):
                    continue
                if kernels[name] is getattr(blk, "kernel", None):
                    continue  # a NativeBlock: its own reset() reset this kernel, once
                msg = self.eng.reset_kernel(self.block_index[name], self.t0)
                if msg is not None:
                    exc = _kernel_error(kernels[name], msg)
                    raise reset_error(name, self.t0, exc) from exc
            self._ran = True  # from here the FMU kernels hold the FMUs' state
            return self._loop(SimulationError, SimulationInterrupted, _Progress)
        finally:
            if hasattr(self, "eng"):
                self.eng.close()
            self._sync_back()

    def _sync_back(self) -> None:
        for name, blk in self.master.diagram.blocks.items():
            k = self.kernels.get(name) if hasattr(self, "kernels") else None
            if k is None:
                continue
            if _is_fmu_kernel(k):
                if not getattr(self, "_ran", False):
                    continue  # never stepped: the block's own state (t0) stands
                blk._t, blk._inputs_at, failed = self.mod.fmu_state(k)
                blk._failed = blk._failed or failed
            else:
                self.sync_back(blk, k)

    def _loop(self, SimulationError: type, SimulationInterrupted: type,
              Progress: type) -> Result:
        from .master import interrupted_message, name_bad, stopped_message

        m, sink, stop, eng = self.master, self.sink, self.stop, self.eng
        H, t0, n_steps = m.step, self.t0, self.n_steps
        log_ports, offsets, total = m.log_ports, m.offsets, m.log_width
        every = m.log_every
        n_log = n_steps // every + 1
        # The log buffer, as the Python master's: the whole log, or one chunk handed to
        # the sink whenever it fills; one spare row for a failing instant between samples.
        rows = n_log + 1 if sink is None else max(1, min(int(sink.chunk_rows), n_log)) + 1
        log = np.full((rows, total), np.nan)
        dt_log = H * every
        index = np.arange(rows, dtype=float)
        times = t0 + dt_log * index
        scratch = np.empty(total)
        eng.set_log(log, scratch, [self.sig_index[key] for key in log_ports])
        if sink is not None:
            sink.open(m.log_columns())
            eng.set_sink_rows(rows - 1)
        show = m.progress if m.progress is not None else (
            sys.stderr.isatty() and n_steps >= 20000)
        bar = Progress(n_steps, "simulating") if show else None
        chunk = 1 if self.on_step is not None else CHUNK_STEPS
        mod = self.mod
        interrupted = False
        k = 0

        def flush(n: int) -> None:  # as the Python master's _Flush
            if n:
                sink.write(times[:n], log[:n])  # type: ignore[union-attr]
            index[:] += n
            np.multiply(index, dt_log, out=times)
            times[:] += t0

        try:
            while True:
                if stop.signum:
                    interrupted = True
                    k = eng.k
                    break
                status = eng.run(chunk)
                k = eng.k
                if status == mod.FULL:
                    flush(eng.n_logged)
                    eng.n_logged = 0
                if bar is not None:
                    bar(max(k - 1, 0))  # the last completed step
                if status in (mod.CHUNK, mod.FULL):
                    continue
                if status == mod.DONE:
                    break
                if status == mod.STOPPED:
                    interrupted = True
                    break
                step, phase, blk_i, message, exc = eng.failure()
                k = step
                t = t0 + step * H
                n_logged = eng.n_logged
                if status == mod.NONFINITE:
                    if step % every:
                        times[n_logged - 1] = t
                    msg = name_bad(log[n_logged - 1], log_ports, offsets, t)
                    cause = None
                else:
                    if isinstance(exc, KeyboardInterrupt):
                        stop.signum = stop.signum or signal.SIGINT
                        interrupted = True
                        break
                    if exc is not None and not isinstance(exc, Exception):
                        raise exc
                    if exc is None:
                        exc = _kernel_error(self.kernels[self._block_name(blk_i)], message)
                    msg = stopped_message(t, step, exc)
                    cause = exc
                    # A block failed mid-instant: log what the signals hold now (the Python
                    # master's rule: not before the first instant is complete, and not twice
                    # for a logged instant), and name a non-finite one as the cause.
                    mid = step > 0 if phase <= 0 else step % every != 0
                    if mid:
                        eng.capture_row(n_logged)
                        times[n_logged] = t
                        eng.n_logged = n_logged + 1
                        if not np.isfinite(log[n_logged].sum()):
                            msg = f"{name_bad(log[n_logged], log_ports, offsets, t)}; {msg}"
                result = self._finish(times, log, eng.n_logged, flush)
                result.error = msg
                if bar is not None:
                    sys.stderr.write("\n")
                raise SimulationError(msg, result) from cause
        except OutputError:  # the log cannot be written: that is the error, not the run
            if sink is not None:
                sink.abort()
            raise
        except KeyboardInterrupt:  # a second Ctrl-C between chunks
            stop.signum = stop.signum or signal.SIGINT
            interrupted = True
            k = eng.k
        result = self._finish(times, log, eng.n_logged, flush)
        if interrupted:
            done = result.time[-1] if result.time.size else t0
            msg = interrupted_message(stop.signum, done, k, n_steps)
            result.error = msg
            if bar is not None:
                sys.stderr.write("\n")
            raise SimulationInterrupted(msg, result, stop.signum)
        return result

    def _block_name(self, i: int) -> str:
        return next(n for n, j in self.block_index.items() if j == i)

    def _finish(self, times: np.ndarray, log: np.ndarray, n: int,
                flush: Callable[[int], None]) -> Result:
        """The log as a Result (the buffer itself, or the sink's after the last chunk),
        marked with the engine that ran."""
        m, sink = self.master, self.sink
        if sink is None:
            res = Result(times[:n], {f"{b}.{p}": log[:n, m.offsets[(b, p)][0]:
                                                     m.offsets[(b, p)][1]]
                                     for b, p in m.log_ports})
        else:
            try:
                flush(n)
                res = sink.close()
            except BaseException:
                sink.abort()
                raise
        res.engine = self.engine_kind
        return res


def _kernel_error(kernel: Any, message: str) -> Exception:
    """A native kernel's failure as the exception its Python block raises: FMUBlock an
    FMUError, the shipped controller blocks a ValueError (controllers/_ports.py), a user's
    kernel (cosim.NativeBlock, kind "user:...") a RuntimeError."""
    kind = _engine_module().kernel_kind(kernel)
    if kind in ("fmu2", "fmu3"):
        return FMUError(message)
    if kind.startswith("user:"):
        return RuntimeError(message)
    return ValueError(message)


def _plain_fmu_block(blk: Any) -> bool:
    """An FMUBlock as the class defines it (the FMU kernel makes its calls): not a subclass,
    no method replaced on the instance (an FMI 3.0 block binds its own update variant)."""
    if type(blk) is not FMUBlock:
        return False
    own = vars(blk)
    if any(n in own for n in ("outputs", "partial_outputs", "evaluator", "reset")):
        return False
    update = own.get("update")
    return update is None or getattr(update, "__func__", None) is FMUBlock._update3


def _is_fmu_kernel(kernel: Any) -> bool:
    return kernel is not None and _engine_module().kernel_kind(kernel) in ("fmu2", "fmu3")

