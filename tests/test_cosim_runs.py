"""One run owns its output folder (issue "Nothing lost, nothing silent", items 1-4 and
the Master arguments of item 8): refused reuse, --overwrite, failed and interrupted runs
keep their marked partial log, full disks and unwritable folders, the streamed log read
back bit for bit. The signals and file-size limits go to real `soacosim run` processes."""

from __future__ import annotations

import json
import math
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim import Diagram, Master, Result, SimulationInterrupted
from cosim.block import Port
from cosim.cli import main
from cosim.outputs import read_manifest, sha256_file
from cosim.result import ParquetLog
from cosim.runner import run_scenario
from cosim.scenario import ScenarioError, build_diagram, check, load

# The CTC loop driven unstable: the FMU's integration diverges within ten steps.
UNSTABLE = '[controller]\nkp = 1e9\nkv = 1e5\n[limits]\ntorque = false\n[master]\nduration = 2.0\n'


def scenario(tmp_path: Path, name: str, duration: float, extra: str = "") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\n{extra}[master]\nduration = {duration}\n')
    return path


def soacosim(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cosim", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd="/", **kw)


def listed_files_are_the_files(folder: Path) -> dict:
    """The manifest lists exactly the files present, each with its size and SHA-256:
    nothing truncated, nothing left from another run."""
    man = read_manifest(folder)
    present = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                     if p.is_file() and p.name != "manifest.json")
    assert sorted(f["path"] for f in man["files"]) == present
    for f in man["files"]:
        assert (folder / f["path"]).stat().st_size == f["size"]
        assert sha256_file(folder / f["path"]) == f["sha256"]
    assert not [p for p in folder.parent.iterdir() if ".tmp-" in p.name or ".old-" in p.name]
    return man


def same_bits(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype == b.dtype == np.float64 and a.shape == b.shape
    assert a.tobytes() == b.tobytes()


def test_reused_folder_refused_overwrite_replaces_whole_failed_run_never_mixes(tmp_path,
                                                                               capsys):
    good = scenario(tmp_path, "good", 0.3)
    out = tmp_path / "out"
    assert main(["run", str(good), "--out", str(out), "--plot", "--quiet"]) == 0
    first = listed_files_are_the_files(out)
    assert first["status"] == "complete" and (out / "tracking.png").exists()
    capsys.readouterr()
    # Reuse without --overwrite: refused, one line, the folder untouched.
    assert main(["run", str(good), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--overwrite" in err and str(out) in err
    assert read_manifest(out) == first
    # --overwrite with another format: the old folder is replaced whole.
    assert main(["run", str(good), "--out", str(out), "--quiet", "--overwrite",
                 "--format", "csv"]) == 0
    man = listed_files_are_the_files(out)
    assert sorted(f["path"] for f in man["files"]) == ["metadata.json", "result.csv",
                                                        "result.parquet", "summary.json"]
    same_bits(Result.load(out, "csv")["plant.q"], Result.load(out, "parquet")["plant.q"])
    # A failing run over a good one: its partial log, marked failed, and nothing old.
    bad = tmp_path / "bad.toml"
    bad.write_text(UNSTABLE)
    capsys.readouterr()
    assert main(["run", str(bad), "--out", str(out), "--quiet", "--overwrite"]) == 1
    assert "fmi2DoStep failed" in capsys.readouterr().err
    man = listed_files_are_the_files(out)
    assert man["status"] == "failed" and "fmi2DoStep failed" in man["error"]
    assert sorted(f["path"] for f in man["files"]) == ["metadata.json", "result.parquet"]
    part = Result.load(out, partial=True)
    assert part.error and "fmi2DoStep failed" in part.error
    assert 2 <= part.time.size < 20 and part.metadata["scenario"]["name"] == "bad"


def test_failed_run_through_the_api_raises_with_the_partial_log_of_the_folder(tmp_path):
    from cosim.master import SimulationError

    sc = check({"controller": {"kp": 1e9, "kv": 1e5}, "limits": {"torque": False},
                "master": {"duration": 1.0}})
    with pytest.raises(SimulationError, match="fmi2DoStep failed") as info:
        run_scenario(sc, tmp_path / "r", progress=False)
    part = info.value.result
    back = Result.load(tmp_path / "r", partial=True)
    same_bits(part.time, back.time)
    same_bits(part["plant.q"], back["plant.q"])


def test_every_format_reads_back_bit_for_bit(tmp_path):
    sc = load("joint_actc_x1.5").with_changes(master={"duration": 0.4})
    ref, rec = run_scenario(sc, None, progress=False)  # in memory: never touched a file
    res, rec2 = run_scenario(sc, tmp_path / "r", progress=False,
                             formats=("parquet", "csv", "mat"))
    assert rec2["rms_error_rad"] == rec["rms_error_rad"]
    for fmt in ("parquet", "csv", "mat"):
        back = Result.load(tmp_path / "r", fmt)
        same_bits(back.time, ref.time)
        assert list(back.signals) == list(ref.signals)
        for key in ref.signals:
            same_bits(back[key], ref[key])
    meta = json.loads((tmp_path / "r" / "metadata.json").read_text())
    assert meta["formats"] == ["parquet", "csv", "mat"] and meta["samples"] == 401


def test_streamed_log_in_many_chunks_equals_the_in_memory_log(tmp_path):
    sc = load("ellipse_actc_x1").with_changes(master={"duration": 0.3})
    d, ctx = build_diagram(sc)
    try:
        ref = Master(d, 1e-3, log_every=3, log=ctx["log"]).run(0.6, t0=0.3)
        sink = ParquetLog(tmp_path / "log.parquet", chunk_rows=7)
        res = Master(d, 1e-3, log_every=3, log=ctx["log"]).run(0.6, t0=0.3, log_to=sink)
    finally:
        d.blocks["plant"].close()
    import pyarrow.parquet as pq

    assert pq.ParquetFile(tmp_path / "log.parquet").num_row_groups == 15  # 101 rows / 7
    same_bits(res.time, ref.time)
    for key in ref.signals:
        same_bits(res[key], ref[key])
    assert not list(tmp_path.glob(".*"))


class Clock:
    """y = t; sends itself `signum` at t_signal (a user's Ctrl-C, in process)."""

    def __init__(self, t_signal: float, signum: int) -> None:
        self.name, self.t_signal, self.signum = "clock", t_signal, signum
        self.input_ports, self.output_ports = (), (Port("y", 1),)
        self.sample_time, self.parameters = 0.0, {}
        self._out = {"y": np.zeros(1)}

    def reset(self, t0):
        pass

    def outputs(self, t, inputs):
        self._out["y"][0] = t
        return self._out

    def update(self, t, inputs):
        if abs(t - self.t_signal) < 1e-9:
            os.kill(os.getpid(), self.signum)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_master_stops_at_a_step_boundary_with_the_partial_log(tmp_path, signum):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    d = Diagram().add(Clock(0.5, signum))
    for sink in (None, ParquetLog(tmp_path / f"{signum}.parquet", chunk_rows=4)):
        with pytest.raises(SimulationInterrupted, match="interrupted by SIG") as info:
            Master(d, 0.1).run(10.0, log_to=sink)
        part = info.value.result
        assert info.value.signum == signum and isinstance(info.value, KeyboardInterrupt)
        # The instant whose update took the signal is complete; nothing after it.
        np.testing.assert_array_equal(part.time, 0.1 * np.arange(6))
        np.testing.assert_array_equal(part["clock.y"][:, 0], part.time)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_to_a_run_keeps_the_partial_log_marked_interrupted(tmp_path, signum, code):
    out = tmp_path / "out"
    # 120 s at 1 kHz: over two seconds of simulation after the first row group is written.
    proc = soacosim("run", str(scenario(tmp_path, "long", 120.0)), "--out", str(out),
                    "--quiet")
    deadline = time.monotonic() + 120
    spool = None
    while time.monotonic() < deadline and proc.poll() is None:
        # Mid-run: the first row group of the streamed log is on disk.
        spool = next((p for p in tmp_path.glob(".out.tmp-*/.result.parquet.tmp-*")
                      if p.stat().st_size > 1_000_000), None)
        if spool is not None:
            break
        time.sleep(0.05)
    assert spool is not None, proc.communicate()
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr and stderr.count("\n") == 1
    assert "interrupted" in stderr and str(out) in stderr
    man = listed_files_are_the_files(out)
    assert man["status"] == "interrupted" and signal.Signals(signum).name in man["error"]
    part = Result.load(out, partial=True)
    n = part.time.size
    assert 16384 <= n < 120_001
    same_bits(part.time, 0.0 + 1e-3 * np.arange(n, dtype=float))
    # The partial log is the true log: the same run, short, in memory, agrees bit for bit.
    ref, _ = run_scenario(load("joint_ctc_x1").with_changes(
        name="long", master={"duration": 0.5}), None, progress=False)
    for key in ref.signals:
        same_bits(part[key][:501], ref[key])
    assert np.all(np.isfinite(part["plant.q"]))


def _limit_file_size(limit: int):
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a core dump
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


@pytest.mark.parametrize("duration, fmt, limit, victim", [
    (20.0, "parquet", 1_000_000, "result.parquet"),   # the streamed log, mid-run
    (2.0, "csv", 1_000_000, "result.csv"),            # a file written after the run
])
def test_full_disk_names_the_file_and_leaves_no_truncated_file(tmp_path, duration, fmt,
                                                               limit, victim):
    out = tmp_path / "out"
    proc = soacosim("run", str(scenario(tmp_path, "s", duration)), "--out", str(out),
                    "--quiet", "--format", fmt, preexec_fn=_limit_file_size(limit))
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr and stderr.count("\n") == 1
    assert f"cannot write {out / victim}: File too large" in stderr
    man = listed_files_are_the_files(out)
    assert man["status"] == "failed" and victim in man["error"]
    assert not (out / victim).exists()
    if fmt == "csv":  # the streamed log was complete before the CSV failed: kept
        assert Result.load(out, "parquet", partial=True).time.size == 2001


def test_unwritable_output_refused_before_simulating(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    # Root ignores permission bits but not the immutable attribute.
    lock = ["chattr", "+i", str(locked)] if os.geteuid() == 0 else None
    if lock:
        subprocess.run(lock, check=True)
    else:
        locked.chmod(0o555)
    try:
        # An hour at 1 kHz takes over a minute to simulate: the refusal must come first.
        proc = soacosim("run", str(scenario(tmp_path, "hour", 3600.0)), "--out",
                        str(locked / "out"), "--quiet")
        stdout, stderr = proc.communicate(timeout=45)
    finally:
        if lock:
            subprocess.run(["chattr", "-i", str(locked)], check=True)
        else:
            locked.chmod(0o755)
    assert proc.returncode == 2, stderr
    assert stderr.count("\n") == 1 and "is not writable" in stderr and "Traceback" not in stderr
    assert list(locked.iterdir()) == []


def test_no_room_for_the_log_refused_before_simulating(tmp_path):
    # A 2 MB file system of its own (a tmpfs in a private mount namespace, gone with the
    # process); 60 s at 1 kHz needs more than that in any format.
    small = tmp_path / "small"
    small.mkdir()
    script = ('mount -t tmpfs -o size=2m tmpfs "$0" || exit 9; "$@"; rc=$?; '
              'echo "left: $(ls -A "$0")"; exit $rc')
    cmd = ["unshare", "-rm", "sh", "-c", script,
           str(small), sys.executable, "-m", "cosim", "run",
           str(scenario(tmp_path, "minute", 60.0)), "--out", str(small / "o"), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd="/")
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr
    assert err.count("\n") == 1 and "60001 samples" in err and "MB free" in err, err
    assert proc.stdout.endswith("left: \n")  # nothing created on the small file system


def test_format_flag_and_scenario_field_are_checked(tmp_path, capsys):
    assert main(["run", "joint_ctc_x1", "--out", str(tmp_path / "o"), "--format",
                 "parquet,xls"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'xls'" in err and "parquet, csv, mat" in err
    with pytest.raises(ScenarioError, match=r"\[master\]\.formats: unknown result format"):
        check({"master": {"formats": ["hdf5"]}})
    assert check({"master": {"formats": "csv,mat"}})["master"]["formats"] == ["csv", "mat"]
    assert check({})["master"]["formats"] == ["parquet"]


def test_decimated_result_keeps_logged_samples_and_the_last():
    res = Result(np.arange(1001.0), {"a.y": np.arange(2002.0).reshape(1001, 2)})
    dec = res.decimated(100)
    assert dec.time.size <= 101 and dec.time[-1] == 1000.0 and dec.time[0] == 0.0
    np.testing.assert_array_equal(dec["a.y"], res["a.y"][dec.time.astype(int)])
    assert res.decimated(5000) is res


class Zero:
    def __init__(self):
        self.name, self.input_ports, self.output_ports = "z", (), (Port("y", 1),)
        self.sample_time, self.parameters = 0.0, {}
        self._out = {"y": np.zeros(1)}

    def reset(self, t0):
        pass

    def outputs(self, t, inputs):
        return self._out

    def update(self, t, inputs):
        pass


@pytest.mark.parametrize("args, kwargs, exc, message", [
    (("0.001",), {}, TypeError, r"step must be a real number .* got '0\.001' \(str\)"),
    ((0,), {}, ValueError, r"step must be > 0 s, got 0"),
    ((-1e-3,), {}, ValueError, r"step must be > 0 s"),
    ((math.nan,), {}, ValueError, r"step must be finite, got nan"),
    ((math.inf,), {}, ValueError, r"step must be finite, got inf"),
    ((True,), {}, TypeError, r"step must be a real number"),
    ((None,), {}, TypeError, r"step must be a real number"),
    ((1e-3,), {"log_every": 2.5}, TypeError, r"log_every must be an integer >= 1, got 2\.5"),
    ((1e-3,), {"log_every": 0}, ValueError, r"log_every must be an integer >= 1, got 0"),
    ((1e-3,), {"progress": "yes"}, TypeError, r"progress must be True, False or None"),
])
def test_master_arguments_are_checked(args, kwargs, exc, message):
    with pytest.raises(exc, match=message):
        Master(Diagram().add(Zero()), *args, **kwargs)


@pytest.mark.parametrize("args, kwargs, exc, message", [
    ((math.nan,), {}, ValueError, r"t_end must be finite, got nan"),
    ((math.inf,), {}, ValueError, r"t_end must be finite, got inf"),
    (("5",), {}, TypeError, r"t_end must be a real number .* got '5' \(str\)"),
    ((None,), {}, TypeError, r"t_end must be a real number"),
    ((1.0, math.nan), {}, ValueError, r"t0 must be finite"),
    ((1.0, "0"), {}, TypeError, r"t0 must be a real number"),
    ((1.0,), {"on_step": 3}, TypeError, r"on_step must be callable or None"),
    ((-1.0,), {}, ValueError, r"must be at least one step after t0"),
])
def test_run_arguments_are_checked(args, kwargs, exc, message):
    with pytest.raises(exc, match=message):
        Master(Diagram().add(Zero()), 0.1).run(*args, **kwargs)
    with pytest.raises(TypeError, match="diagram must be a cosim.Diagram, got str"):
        Master("diagram", 0.1)
    assert Master(Diagram().add(Zero()), np.float64(0.1), log_every=np.int64(2)).run(
        np.float32(1.0)).time.size == 6


def test_interrupt_pickles_with_its_partial_log_and_signal():
    import pickle

    part = Result(np.arange(3.0), {"a.y": np.ones((3, 1))})
    back = pickle.loads(pickle.dumps(SimulationInterrupted("stopped", part, signal.SIGTERM)))
    assert str(back) == "stopped" and back.signum == signal.SIGTERM
    assert isinstance(back, KeyboardInterrupt) and back.result.signals["a.y"].shape == (3, 1)
