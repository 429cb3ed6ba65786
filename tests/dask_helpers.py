"""Helpers of the Dask tests: real processes (the CLI, `dask scheduler`, `dask worker`),
found and signalled by PID."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import psutil

BIN = Path(sys.executable).parent


def soacosim(*args: str, **kw) -> subprocess.Popen:
    exe = shutil.which("soacosim", path=str(BIN)) or "soacosim"
    return subprocess.Popen([exe, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


def run_cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    p = soacosim(*args)
    out, err = p.communicate(timeout=timeout)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def wait_until(pred: Callable[[], bool], timeout: float, what: str,
               proc: subprocess.Popen | None = None) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended (rc {proc.returncode}) before: {what}\n"
                                 f"{proc.stdout.read() if proc.stdout else ''}\n"
                                 f"{proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for: {what}")


def spawned_workers(pid: int) -> list[psutil.Process]:
    """The Dask worker processes below `pid` (multiprocessing-spawned children)."""
    out = []
    for c in psutil.Process(pid).children(recursive=True):
        with contextlib.suppress(psutil.Error):
            cmd = " ".join(c.cmdline())
            if "spawn_main" in cmd and "resource_tracker" not in cmd:
                out.append(c)
    return out


def kill9(proc: psutil.Process) -> None:
    os.kill(proc.pid, signal.SIGKILL)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def dask_cluster(n_workers: int = 2) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """A `dask scheduler` and `n_workers` `dask worker` processes on 127.0.0.1 (random free
    ports, one thread each), stopped at the end."""
    dask = str(BIN / "dask")
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", f"127.0.0.1:{free_port()}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    try:
        for _ in range(n_workers):
            procs.append(subprocess.Popen(
                [dask, "worker", addr, "--nthreads", "1", "--host", "127.0.0.1",
                 "--no-dashboard", "--memory-limit", "0"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
        from distributed import Client

        deadline = time.monotonic() + 90
        while True:
            try:
                with Client(addr, timeout="5s") as c:
                    c.wait_for_workers(n_workers, timeout=60)
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield addr, procs
    finally:
        for p in reversed(procs):
            with contextlib.suppress(psutil.Error):
                for c in psutil.Process(p.pid).children(recursive=True):
                    c.kill()
            p.kill()
            p.wait(timeout=30)
