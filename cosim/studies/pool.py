"""The pool that runs many scenarios for studies and sweeps (Dask): content hashes, execution,
output folders. The thesis study on it is studies/study.py, sweeps studies/sweep.py. (The
"engine" of a run is the master's, python or native; this is the pool its runs go to.)

Every multi-run command runs its runs as Dask tasks: on a `LocalCluster` of worker
processes (one thread each) by default, or on an existing cluster by scheduler address.
The pool gives every run the same guarantees, so that nothing is lost and nothing silent:
- a worker process that dies is reported by name and its run retried once (the local
  scheduler's `allowed-failures` = 1); the other workers' runs continue;
- SIGINT and SIGTERM stop the study cleanly: the caller writes what finished and marks the
  rest, and `StudyInterrupted` carries the exit code 130 / 143;
- each run is named by a content hash of its scenario, so `--resume` reuses exactly the runs
  whose scenario did not change and whose outputs verify against their manifest.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import queue
import shutil
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from ..core.run import tqdm_bar
from ..results.outputs import (
    MANIFEST,
    ManifestError,
    OutputError,
    check_target,
    intact_manifest,
    package_version,
    refuse_replacing_cwd,
    remove_aside,
    sha256_file,
)
from ..scenario.schema import OPTIONAL_SECTIONS

log = logging.getLogger(__name__)

# ------------------------------------------------------------------ content hashes


def content_hash(obj: Any) -> str:
    """SHA-256 of a JSON-able object in canonical form (sorted keys, exact float repr)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def scenario_hash(data: dict[str, Any], path: Path | None = None) -> str:
    """The content hash of a checked scenario: everything that determines its run, so that
    a changed input is never mistaken for the old one. Every field that changes the
    simulation (its name and description do not); the content of each file it reads
    (resolved from the scenario file's `path`): the trajectory file
    (`[trajectory] type = "excitation"`), the robot's URDF and, when its inertia is
    estimated from the geometry (`[plant] estimate_inertia`), the mesh files it names, and
    an FMU named by `[plant] fmu`; and the package's version (the default FMU, the
    controllers and the metrics come with it)."""
    # A section that adds blocks only when enabled (`[sensors]`, `[drive]`) is left out
    # while off: it does not change the run, and the hashes of runs without it stay those
    # of the ideal loop's earlier runs.
    fields = {k: v for k, v in data.items() if k not in ("name", "description")
              and not (k in OPTIONAL_SECTIONS and not v.get("enabled"))}
    if data["trajectory"]["type"] == "excitation":
        from ..scenario.trajectory_files import resolve

        fields["trajectory_file_sha256"] = _file_sha256(resolve(data["trajectory"]["file"],
                                                                path))
    fields["input_files_sha256"] = _input_files(data, path)
    fields["package_version"] = package_version()
    return content_hash(fields)


def _named(path: Path | None, name: str) -> Path:
    """A file a scenario names: relative names are relative to the scenario's folder."""
    p = Path(name)
    return path.parent / p if path is not None and not p.is_absolute() else p


def _input_files(data: dict[str, Any], path: Path | None) -> dict[str, str | None]:
    """{what: SHA-256} of the robot and plant files a scenario reads (None: not readable;
    the run then fails and says why)."""
    out: dict[str, str | None] = {}
    p, r = data.get("plant", {}), data.get("robot", {})
    urdf_name = p.get("urdf") or (r.get("urdf") if r.get("model") == "urdf" else "")
    if urdf_name:
        urdf = _named(path, urdf_name)
        out["urdf"] = _file_sha256(urdf)
        if p.get("estimate_inertia"):
            for name, file in _mesh_files(urdf).items():
                out[f"mesh {name}"] = _file_sha256(file) if file is not None else None
    if p.get("fmu", "default") != "default":
        out["fmu"] = _file_sha256(_named(path, p["fmu"]))
    return out


def _mesh_files(urdf: Path) -> dict[str, Path | None]:
    """Every <mesh filename> of a URDF and the file it resolves to (None: not found)."""
    import xml.etree.ElementTree as ET

    from plant.inertia import resolve_mesh

    try:
        root = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError):
        return {}
    out: dict[str, Path | None] = {}
    for el in root.iter("mesh"):
        name = el.get("filename", "")
        if name and name not in out:
            try:
                out[name] = resolve_mesh(name, urdf, None)
            except ValueError:
                out[name] = None
    return out


def _file_sha256(file: Path) -> str | None:
    try:
        st = file.stat()
    except OSError:
        return None
    return _sha256_cached(str(file.resolve()), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=256)
def _sha256_cached(file: str, mtime_ns: int, size: int) -> str | None:
    """A file's SHA-256, looked up once per content stamp: a sweep's thousands of runs
    share one robot file."""
    try:
        return sha256_file(file)
    except OSError:
        return None


# ------------------------------------------------------------------ the pool


class StudyInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a study; what finished was written first. `exit_code` is
    128 + the signal number (130 for SIGINT, 143 for SIGTERM)."""

    def __init__(self, signum: int, outcome: Any = None) -> None:
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = signum
        self.exit_code = 128 + signum
        self.outcome = outcome


class PoolError(OSError):
    """The Dask cluster could not be started or reached."""


@dataclass
class Task:
    """One run for the pool: `fn(*args)` on a worker; `name` is what the user sees."""

    name: str
    key: Any  # a Dask key: ("group", i) lets the scheduler queue the runs of one study
    fn: Callable[..., dict[str, Any]]
    args: tuple[Any, ...]


@dataclass
class Execution:
    """What the pool did: results by task name (None: lost to the infrastructure, see
    `errors`), the signal that stopped it (None if it ran to the end), worker deaths."""

    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    signum: int | None = None
    deaths: list[str] = field(default_factory=list)
    dashboard: str | None = None
    workers: int = 0
    wall_time_s: float = 0.0


class StopSignals:
    """The first SIGINT or SIGTERM while a study runs, recorded, never raised: the study
    looks at `signum` between its stages and in its wait for runs, so no stage (the cluster's
    start, its close, a manifest being written) is cut in half by an exception. Later
    signals are ignored until the study has written what finished."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum


@contextlib.contextmanager
def stop_signals(stop: StopSignals | None = None) -> Iterator[StopSignals]:
    """SIGINT and SIGTERM recorded in a StopSignals (a new one, or `stop` when a caller
    already holds one: then nothing is changed) while the block runs."""
    if stop is not None:
        yield stop
        return
    stop = StopSignals()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, stop)
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _quiet_distributed(level: int = logging.CRITICAL) -> Iterator[None]:
    """Dask logs every worker restart and every cancelled task at WARNING; the pool
    reports those itself, in one line each."""
    names = ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker",
             "distributed.core", "distributed.client", "distributed.comm",
             "distributed.deploy.spec", "tornado", "asyncio", "bokeh")
    saved = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(level)
    try:
        yield
    finally:
        for n, lv in saved.items():
            logging.getLogger(n).setLevel(lv)


class IgnoreSigint(WorkerPlugin):
    """Makes a local worker process ignore SIGINT: the client stops the cluster itself."""

    def setup(self, worker: Any) -> None:
        import threading

        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def scheduler_address(scheduler: str | None) -> str | None:
    """`--scheduler` or, when not given, DASK_SCHEDULER_ADDRESS; None: a local cluster."""
    addr = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    if addr is not None and "://" not in addr and ":" not in addr:
        raise ValueError(f"--scheduler {addr!r}: expected an address like tcp://host:8786")
    return addr


# The scheduler settings of a local cluster. allowed-failures 1: a run whose worker dies is
# retried once, then reported lost (KilledWorker). worker-saturation 1.0: a worker holds
# only the run it is running, so a death names exactly that run. No MALLOC_TRIM_THRESHOLD_
# (Dask's default sets 65536 before spawning a worker): it also freezes glibc's mmap
# threshold at 128 KiB, so every log-sized numpy array of a run is mmap'd and page-faulted
# anew; measured (bench/sweep.py's run, one process): 0.21 s of CPU a run with it, 0.13 s
# without. The runs' memory is small and returned when their process ends. No statistical
# profiler (a 10-ms sampling thread) and an event-loop health check every 1 s, not 20 ms:
# each takes the GIL from the run's thread; at load average 13, 24 runs took 10.4-10.6 s
# with them quieted, 11.6-12.7 s without (the dashboard keeps its task stream).
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.scheduler.allowed-failures": 1,
    "distributed.scheduler.worker-saturation": 1.0,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
}


def _worker_env() -> dict[str, str]:
    # One BLAS/OpenMP thread per worker process: the workers are the parallelism.
    return {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "MPLBACKEND": "Agg"}


@dataclass
class _Session:
    """One `execute` call's cluster, client and runs in flight: its stages fill it in as they
    go, so that the clean-up closes whatever was opened when a signal stopped it."""

    address: str | None                  # the scheduler's; None: a local cluster
    by_key: dict[Any, Task]
    cluster: Any = None
    client: Any = None
    futures: list[Any] = field(default_factory=list)
    bar: Any = None                      # the progress bar, with `progress`
    deaths: queue.Queue[dict[str, Any]] = field(default_factory=queue.Queue)
    known: dict[str, tuple[str, int | None]] = field(default_factory=dict)  # address -> (name, pid)


def execute(tasks: list[Task], *, workers: int | None = None, scheduler: str | None = None,
            dashboard_address: str = ":8787", echo: Callable[[str], Any] = log.info,
            progress: bool = False, label: str = "runs",
            on_result: Callable[[Task, dict[str, Any] | None, str | None], Any] | None = None,
            on_ready: Callable[[], Any] | None = None, stop: StopSignals | None = None,
            ) -> Execution:
    """Run `tasks` on Dask and call `on_result(task, result, error)` in this thread as each
    ends (error: the infrastructure lost it, e.g. its worker died twice). `on_ready()` is
    called once the cluster is up (or at once when there is nothing to run, or a signal
    came first), before any task: a caller writes its output folder there, so that a
    cluster that cannot be started or reached (PoolError) leaves the folder as it was.
    SIGINT/SIGTERM (recorded in `stop`, or in one of its own) stop it: running tasks are
    cancelled and `Execution.signum` says which signal. `echo` takes each line about the
    cluster and lost workers (default: this module's logger at INFO)."""
    ex = Execution()
    t0 = time.perf_counter()
    address = scheduler_address(scheduler)
    n = workers if workers is not None else default_workers()
    if n < 1:
        raise ValueError(f"--workers must be >= 1, got {n}")
    s = _Session(address, {t.key: t for t in tasks})
    with stop_signals(stop) as stop, _quiet_distributed():
        try:
            if tasks and stop.signum is None:
                _connect(s, n, dashboard_address, stop)
            if on_ready is not None:
                on_ready()
            if tasks and stop.signum is None:
                _announce(s, ex, f"{len(tasks)} {label}", echo)
                _submit(s, tasks)
            if tasks and stop.signum is None:
                if progress and sys.stderr.isatty():  # no bar in a log file or a pipe
                    s.bar = tqdm_bar(len(tasks), label, "run")
                _collect(s, ex, echo, on_result, stop)
        finally:
            _close(s, stopped=stop.signum is not None)
        ex.signum = stop.signum
    ex.wall_time_s = time.perf_counter() - t0
    return ex


# How long a scheduler address may take to answer as a Dask scheduler.
CONNECT_TIMEOUT_S = 10.0


def _in_terminal_foreground() -> bool:
    """True when this process is in the foreground process group of its terminal (where
    Ctrl-C signals every process of the group)."""
    try:
        fd = os.open("/dev/tty", os.O_RDONLY | os.O_NOCTTY)
    except OSError:
        return False
    try:
        return os.tcgetpgrp(fd) == os.getpgrp()
    except OSError:
        return False
    finally:
        os.close(fd)


def _connect(s: _Session, n: int, dashboard_address: str,
             stop: StopSignals | None = None) -> None:
    """A client of a new local cluster of `n` workers, or of the scheduler at `s.address`."""
    import dask
    import distributed

    if s.address is not None:
        s.client = _remote_client(s.address)
        return
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        # Ctrl-C in a terminal signals the whole process group, the starting workers too:
        # those that inherit SIGINT ignored stay quiet (IgnoreSigint covers the ones the
        # nanny restarts later), but then a Ctrl-C during the start is not seen here. So
        # the start ignores it only in a terminal's foreground group; anywhere else (a
        # signal sent to this process alone) it is recorded like at any other moment.
        handler = signal.getsignal(signal.SIGINT)
        if _in_terminal_foreground():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            s.cluster = distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True,
                dashboard_address=dashboard_address,
                silence_logs=logging.CRITICAL, env=_worker_env())
        except Exception as exc:
            if stop is not None and stop.signum is not None:
                return  # a worker stopped by the same Ctrl-C: the study was interrupted
            raise PoolError(f"cannot start a local Dask cluster of {n} worker(s) "
                            f"(--dashboard-address {dashboard_address}?): "
                            f"{type(exc).__name__}: {_one_line(exc)}") from None
        finally:
            signal.signal(signal.SIGINT, handler)
    s.client = distributed.Client(s.cluster)
    s.client.register_plugin(IgnoreSigint(), name="soacosim-ignore-sigint")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]


def _remote_client(address: str) -> Any:
    """A client of the scheduler at `address`, within CONNECT_TIMEOUT_S whatever answers
    there: a closed port is refused at once, and a server that is not a Dask scheduler
    (an HTTP server keeps the handshake waiting; random bytes read as a message length of
    exabytes) is named in one line, not a hang or a MemoryError."""
    import threading

    import distributed

    _probe(address)
    box: dict[str, Any] = {}

    def connect() -> None:
        try:
            box["client"] = distributed.Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
        except BaseException as exc:  # handed to the caller's thread
            box["error"] = exc

    # The handshake runs in a thread: Dask's own timeout does not cover a server that
    # accepts the connection and never answers in Dask's protocol.
    t = threading.Thread(target=connect, name="soacosim-connect", daemon=True)
    t.start()
    t.join(CONNECT_TIMEOUT_S + 5.0)
    if "client" in box:
        return box["client"]
    err = box.get("error")
    if t.is_alive():
        what = f"no answer in Dask's protocol within {CONNECT_TIMEOUT_S + 5.0:.0f} s"
    elif isinstance(err, MemoryError | ValueError | TypeError | KeyError | IndexError):
        # the reply's bytes read as Dask's frames: what they decode to means nothing
        what = f"the reply is not Dask's protocol ({type(err).__name__} decoding it)"
    else:
        what = f"{type(err).__name__}: {_one_line(err)}"
    raise PoolError(f"--scheduler {address}: cannot connect: {what}; is a Dask scheduler "
                    f"listening there (`dask scheduler` prints its address)?")


def _probe(address: str) -> None:
    """Refuse at once a tcp:// address whose port takes no connection."""
    import socket

    from distributed.comm import parse_address, parse_host_port

    try:
        proto, loc = parse_address(address)
        host, port = parse_host_port(loc) if proto == "tcp" else (None, None)
    except (ValueError, TypeError):
        raise PoolError(f"--scheduler {address}: not an address like "
                        f"tcp://host:8786") from None
    if host is None:
        return
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise PoolError(f"--scheduler {address}: cannot connect: "
                        f"{exc.strerror or _one_line(exc) or type(exc).__name__}; is a Dask "
                        f"scheduler listening there?") from None


def _announce(s: _Session, ex: Execution, what: str, echo: Callable[[str], Any]) -> None:
    """Learn the workers (names and pids, so that a death is reported by name) and say where
    `what` runs."""
    client = s.client
    ex.dashboard = client.dashboard_link if _has_dashboard(client) else None
    info = client.scheduler_info()
    pids: dict[str, int] = {}
    with contextlib.suppress(Exception):
        pids = client.run(os.getpid)
    for addr, w in info.get("workers", {}).items():
        s.known[addr] = (str(w.get("name", addr)), pids.get(addr))
    ex.workers = len(s.known)
    where = "local cluster" if s.address is None else f"scheduler {s.address}"
    echo(f"{what} on a {where} with {ex.workers} worker(s)"
         + (f"; dashboard {ex.dashboard}" if ex.dashboard else ""))


def _submit(s: _Session, tasks: list[Task]) -> None:
    """Listen for workers that leave unexpectedly, then submit every task."""

    def on_event(event: Any) -> None:
        msg = event[1] if isinstance(event, tuple) else event
        if (isinstance(msg, dict) and msg.get("action") == "remove-worker"
                and not msg.get("expected")):
            s.deaths.put(msg)

    s.client.subscribe_topic("all", on_event)
    s.futures = [s.client.submit(t.fn, *t.args, key=t.key, pure=False) for t in tasks]


def _collect(s: _Session, ex: Execution, echo: Callable[[str], Any],
             on_result: Callable[[Task, dict[str, Any] | None, str | None], Any] | None,
             stop: StopSignals) -> None:
    """Take each run's result as it ends, in this thread, reporting worker deaths between;
    until every run ended or a signal came (`stop`)."""
    import distributed

    n_failed = 0
    ac = distributed.as_completed(s.futures)
    remaining = len(s.futures)
    while remaining and stop.signum is None:
        batch = ac.next_batch(block=False) if ac.has_ready() else []
        _report_deaths(s.deaths, s.known, s.by_key, ex, echo, s.bar)
        if not batch:
            time.sleep(0.05)
            continue
        for fut in batch:
            remaining -= 1
            task = s.by_key[fut.key]
            res, err = _outcome(fut)
            if res is not None:
                ex.results[task.name] = res
                w = res.get("worker")
                if w:  # workers restarted after a death are new to `known`
                    s.known[w] = (str(res.get("worker_name", w)), res.get("worker_pid"))
                if res.get("status") != "complete":
                    n_failed += 1
            else:
                ex.errors[task.name] = err or "lost"
                n_failed += 1
            if on_result is not None:
                on_result(task, res, err)
            if s.bar is not None:
                s.bar.set_postfix_str(f"failed {n_failed}", refresh=False)
                s.bar.update(1)
    _report_deaths(s.deaths, s.known, s.by_key, ex, echo, s.bar)


def _outcome(fut: Any) -> tuple[dict[str, Any] | None, str | None]:
    """A finished future's result, or why the infrastructure lost it; then released."""
    res: dict[str, Any] | None = None
    err: str | None = None
    try:
        res = fut.result()
    except Exception as exc:  # the infrastructure lost the run
        err = _lost_message(exc)
    fut.release()
    return res, err


def _close(s: _Session, stopped: bool) -> None:
    """Close the bar, the client and the local cluster; on a remote cluster a stopped
    pool's unfinished runs are cancelled (a local cluster goes with its workers)."""
    if s.bar is not None:
        s.bar.close()
    if s.client is not None:
        with contextlib.suppress(Exception):
            s.client.unsubscribe_topic("all")
        if stopped and s.address is not None:
            with contextlib.suppress(Exception):
                s.client.cancel([f for f in s.futures if not f.done()], force=True)
        with contextlib.suppress(Exception):
            s.client.close(timeout=10)
    if s.cluster is not None:
        with contextlib.suppress(Exception):
            s.cluster.close(timeout=10)


def _has_dashboard(client: Any) -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return bool(client.scheduler_info().get("services", {}).get("dashboard"))


def _lost_message(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return ("lost: its worker process died twice while running it (Dask KilledWorker; "
                "retried once)")
    return f"lost: {name}: {exc}"


def _report_deaths(deaths: queue.Queue[dict[str, Any]], known: dict[str, tuple[str, Any]],
                   by_key: dict[str, Task], ex: Execution, echo: Callable[[str], Any],
                   bar: Any) -> None:
    while True:
        try:
            msg = deaths.get_nowait()
        except queue.Empty:
            return
        addr = str(msg.get("worker", "?"))
        name, pid = known.get(addr, (addr, None))
        runs = sorted(by_key[k].name for k in msg.get("processing-tasks", ()) if k in by_key)
        who = f"worker {name} ({addr}" + (f", pid {pid}" if pid else "") + ")"
        line = (f"{who} died" + (f" while running {', '.join(runs)}; Dask retries "
                                 f"{'it' if len(runs) == 1 else 'them'}" if runs else ""))
        ex.deaths.append(line)
        if bar is not None:
            bar.write(line, file=sys.stderr)
        else:
            echo(line)


# ------------------------------------------------------------------ one run, on its worker


def worker_identity() -> dict[str, Any]:
    """Which Dask worker runs the calling task (address, name, pid); empty outside Dask."""
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return {}
    return {"worker": str(w.address), "worker_name": str(w.name), "worker_pid": os.getpid()}


def run_to_folder(sc: Any, target: Path, *, plot: bool, engine: str | None = None,
                  run_hash: str | None = None) -> dict[str, Any]:
    """One run of a study or a sweep, on its worker: the scenario `sc` into its own run
    folder `target` (replaced whole; owned and atomic, results/outputs.py RunFolder), and
    its summary record. `engine` (None: the scenario's) as run_scenario's. `run_hash`, the
    run's content hash, is written into the folder's manifest (field `hash`): a resume
    whose study manifest is damaged still knows what the folder holds."""
    from .runner import run_scenario

    _, rec = run_scenario(sc, target, overwrite=True, plot=plot, progress=False,
                          engine=engine,
                          manifest_fields=None if run_hash is None else {"hash": run_hash})
    return rec


# ------------------------------------------------------------------ output folders


def prepare_target(out: Path, *, overwrite: bool, resume: bool) -> dict[str, Any] | None:
    """Make `out` ready for a study: refuse a non-empty folder unless overwrite (the old one
    is removed whole) or resume (its manifest is returned). Checked before any work."""
    old = check_study_target(out, overwrite=overwrite, resume=resume)
    make_study_target(out, overwrite=overwrite)
    return old


def check_study_target(out: Path, *, overwrite: bool, resume: bool) -> dict[str, Any] | None:
    """prepare_target's checks, changing nothing: refuse what `out` cannot be; with
    `resume`, its manifest."""
    if overwrite and resume:
        raise ValueError("--overwrite and --resume exclude each other")
    mode = "overwrite" if overwrite else "resume" if resume else "new"
    check_target(out, mode)
    if overwrite:
        refuse_replacing_cwd(out)
    if resume and out.exists() and any(out.iterdir()):
        return _resume_manifest(out)
    return None


def make_study_target(out: Path, *, overwrite: bool) -> None:
    """prepare_target's changes, once the checks passed and the cluster is up: an old
    folder removed whole with `overwrite` (a symlink `out` itself is replaced, never
    followed), then `out` made."""
    if overwrite and (out.is_symlink() or (out.exists() and any(out.iterdir()))):
        remove_aside(out)
    out.mkdir(parents=True, exist_ok=True)


def _resume_manifest(out: Path) -> dict[str, Any]:
    """The manifest of the study or sweep that --resume continues. A damaged one (truncated,
    changed, not a study's) is no reason to lose the runs that are intact: it comes back as
    {"runs": [], "damaged": why}, and the caller verifies each run folder on its own. A
    folder that holds neither a manifest nor anything a study or sweep writes is refused."""
    try:
        old = intact_manifest(out)
        if not isinstance(old.get("runs"), list):
            raise ManifestError(f"{out / MANIFEST}: not the manifest of a study or sweep "
                                "(it lists no runs)")
        return old
    except ManifestError as exc:
        if not _holds_runs(out):
            raise OutputError(f"--out {out}: --resume continues a study or sweep in its "
                              f"folder, and {out} holds none: {exc.detail}, and no run "
                              "folders; give the folder of the study or sweep to continue, "
                              "or a new --out") from None
        return {"runs": [], "damaged": exc.detail}


def _holds_runs(out: Path) -> bool:
    """Whether `out` holds what a study or sweep writes besides its manifest."""
    if any((out / f).exists() for f in ("results.parquet", "journal.jsonl", "sweep.toml",
                                         "summary.json")):
        return True
    dirs = [p for p in out.iterdir() if p.is_dir()]
    dirs += [p for p in (out / "runs").iterdir() if p.is_dir()] if (out / "runs").is_dir() else []
    return any((p / MANIFEST).exists() for p in dirs)


def remove_stale_temporaries(out: Path) -> None:
    """Temporary run folders left by workers that were stopped or killed mid-run."""
    for p in out.glob(".*.tmp-*"):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
