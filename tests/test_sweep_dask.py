"""Sweeps on real Dask processes (issue 14): a LocalCluster and a separately started
`dask scheduler` + two `dask worker` processes give the same rows; kill -9 of a worker, a
Ctrl-C and --resume lose nothing; a failing run is a `failed` row. Rows are compared
without the columns that say where and how fast a run ran (MACHINE_COLUMNS: wall_time_s,
worker)."""

from __future__ import annotations

import json
import os
import signal

import pyarrow.parquet as pq
import pytest
from dask_helpers import (
    dask_cluster,
    kill9,
    run_cli,
    soacosim,
    spawned_workers,
    wait_until,
)

from cosim.outputs import read_manifest, verify
from cosim.sweep import MACHINE_COLUMNS, SweepError, load_sweep, parse_sweep

# 2 gains x 4 mass factors x 3 draws of per-link plant mass errors = 24 runs of 0.2 s;
# Kp = 1e8 without torque limits makes the loop diverge in a few steps: 12 failed rows.
SWEEP = """
base = "joint_ctc_x1"
name = "t"
[set]
"master.duration" = 0.2
"limits.torque" = false
[grid]
"controller.kp" = [100.0, 1e8]
"controller.mass_factor" = {{ start = 0.5, stop = 2.0, num = 4 }}
[random]
runs = 3
seed = 7
"plant.link_mass_factor" = {{ dist = "normal", mean = 1.0, std = 0.05, per_link = true }}
{extra}
"""
N_RUNS = 24


def _write(path, extra=""):
    path.write_text(SWEEP.format(extra=extra))
    return path


def _rows(folder):
    t = pq.read_table(folder / "results.parquet")
    t = t.drop_columns(list(MACHINE_COLUMNS))
    # JSON text compares NaN equal to NaN and floats by their exact repr
    return [json.dumps(r, sort_keys=True) for r in t.to_pylist()]


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("sweep") / "t.toml")


@pytest.fixture(scope="module")
def local_run(sweep_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    r = run_cli("sweep", str(sweep_file), "--out", str(out), "--workers", "2",
                "--dashboard-address", ":0")
    assert r.returncode == 0, r.stderr
    return out, r


def test_issue_shape_and_checks(tmp_path):
    issue = tmp_path / "issue.toml"
    issue.write_text("""
base = "joint_actc-scaled_x1.5"      # a shipped scenario name or a path
[set]                                 # fixed overrides for every run
"master.duration" = 2.0
[grid]                                # full factorial over these
"controller.mass_factor" = [0.5, 1.0, 1.5, 2.0]
"controller.kp" = [50.0, 100.0]
[random]                              # Monte Carlo draws, crossed with the grid
runs = 5
seed = 1
"plant.mass_factor" = { dist = "uniform", low = 0.8, high = 1.2 }
""")
    sw = load_sweep(issue)
    assert len(sw.runs) == 4 * 2 * 5
    assert [(r.values["controller.mass_factor"], r.values["controller.kp"])
            for r in sw.runs[:10:5]] == [(0.5, 50.0), (0.5, 100.0)]
    draws = [r.values["plant.mass_factor"] for r in sw.runs[:5]]
    assert all(0.8 <= d <= 1.2 for d in draws) and len(set(draws)) == 5
    # the same draws at every grid point (crossed), the same again from the same seed
    assert [r.values["plant.mass_factor"] for r in sw.runs[35:40]] == draws
    assert [r.values["plant.mass_factor"] for r in load_sweep(issue).runs[:5]] == draws
    assert sw.runs[0].data["master"]["duration"] == 2.0
    assert len({r.hash for r in sw.runs}) == 40

    def err(text):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(SweepError) as e:
            load_sweep(bad)
        assert str(e.value).startswith("sweep bad.toml: ")
        return str(e.value)

    msg = err('base = "joint_ctc_x1"\n[grid]\n"controller.kpp" = [1.0]')
    assert "controller.kpp" in msg and "'controller.kp'" in msg
    assert "plant.mas" in err('base = "joint_ctc_x1"\n[random]\nruns = 2\n'
                              '"plant.mas" = { dist = "normal", mean = 1, std = 0.1 }')
    assert "allowed: uniform, normal, log-normal" in err(
        'base = "joint_ctc_x1"\n[random]\n"plant.mass_factor" = { dist = "beta", a = 1 }')
    msg = err('base = "joint_ctc_x1"\n[grid]\n"controller.mass_factor" = [1.0, -1.0]')
    assert "run 1" in msg and "[controller].mass_factor must be > 0" in msg
    msg = err('base = "joint_ctc_x1"\nmetrics = ["rms_eror_rad"]\n[set]\n'
              '"master.duration" = 0.01')
    assert "rms_eror_rad" in msg and "'rms_error_rad'" in msg
    rng = parse_sweep({"base": "joint_ctc_x1",
                       "grid": {"controller.kv": {"start": 1.0, "stop": 100.0, "num": 3,
                                                  "scale": "log"}},
                       "random": {"runs": 2, "seed": 3, "plant.link_mass_factor": {
                           "dist": "log-normal", "mean": 0.0, "sigma": 0.1,
                           "per_link": True}}})
    assert [r.values["controller.kv"] for r in rng.runs[::2]] == pytest.approx([1, 10, 100])
    assert len(rng.runs[0].values["plant.link_mass_factor"]) == 6


def test_local_and_external_cluster_same_rows_killed_worker_and_failed_rows(
        local_run, sweep_file, tmp_path):
    out_local, r = local_run
    assert "dashboard http://" in r.stdout
    rows = pq.read_table(out_local / "results.parquet").to_pylist()
    assert [x["index"] for x in rows] == list(range(N_RUNS))
    failed = [x for x in rows if x["status"] == "failed"]
    assert len(failed) == 12 and all(x["controller.kp"] == 1e8 for x in failed)
    assert all(" at t = 0.0" in x["error"] for x in failed)  # the step where it diverged
    assert any("= nan is not finite" in x["error"] for x in failed)
    ok = [x for x in rows if x["status"] == "complete"]
    assert all(x["error"] is None and x["rms_error_rad"] > 0 for x in ok)
    assert len({x["worker"] for x in rows}) == 2
    man = read_manifest(out_local)
    assert man["status"] == "complete" and len(man["runs"]) == N_RUNS
    assert (out_local / "sweep_heatmap.png").stat().st_size > 0  # two numeric axes
    assert (out_local / "sweep_distribution.png").stat().st_size > 0
    assert "failed: 12" in (out_local / "report.md").read_text()

    with dask_cluster(2) as (addr, procs):
        victims = spawned_workers(procs[1].pid)
        assert len(victims) == 1
        from distributed import Client

        with Client(addr, timeout="20s") as c:
            # Both workers import the run stack first: a run takes ~50 ms, and a worker
            # still in its first import (~1 s) could see the other take every run.
            c.run(lambda: __import__("cosim.sweep"))
            victim = next(a for a, pid in c.run(os.getpid).items() if pid == victims[0].pid)
        out = tmp_path / "ext"
        p = soacosim("sweep", str(sweep_file), "--out", str(out), "--scheduler", addr)
        journal = out / "journal.jsonl"

        def workers() -> set[str]:
            text = journal.read_text() if journal.exists() else ""
            # complete lines only: the sweep may be writing the last one
            return {json.loads(ln)["row"].get("worker") for ln in text.split("\n")[:-1]
                    if ln.strip()}

        # Killed once it has finished a run: that row stays its own, the rest go elsewhere.
        wait_until(lambda: victim in workers(), 120, "a run done by the worker to kill", p)
        kill9(victims[0])
        stdout, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, stderr
    # the death is reported as a progress line: on stdout without a terminal (no progress
    # bar to write beside), on stderr beside the bar in a terminal
    report = stdout + stderr
    assert "died" in report and f"pid {victims[0].pid}" in report
    assert "Traceback" not in stderr
    assert _rows(out) == _rows(out_local)
    ext = pq.read_table(out / "results.parquet").column("worker").to_pylist()
    assert len(set(ext)) >= 2


def test_sigint_then_resume_equals_uninterrupted(local_run, sweep_file, tmp_path):
    out_local, _ = local_run
    out = tmp_path / "int"
    # in a session of its own: Ctrl-C as a terminal sends it, to the whole process group
    # (the CLI and its local worker processes)
    p = soacosim("sweep", str(sweep_file), "--out", str(out), "--workers", "2",
                 "--dashboard-address", ":0", start_new_session=True)
    journal = out / "journal.jsonl"
    wait_until(lambda: journal.exists() and len(journal.read_text().splitlines()) >= 4,
               120, "4 runs done", p)
    os.killpg(p.pid, signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr and "continue with --resume" in stderr
    man = read_manifest(out)
    assert man["status"] == "interrupted"
    done = {x["name"] for x in man["runs"] if x["status"] in ("complete", "failed")}
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert {x["run"] for x in rows} == done and 4 <= len(done) < N_RUNS
    assert all(x["status"] == "interrupted" for x in man["runs"] if x["name"] not in done)
    walls = {x["run"]: x["wall_time_s"] for x in rows if x["status"] == "complete"}

    r = run_cli("sweep", str(sweep_file), "--out", str(out))
    assert r.returncode == 2 and "--resume" in r.stderr and len(r.stderr.splitlines()) == 1
    r = run_cli("sweep", str(sweep_file), "--out", str(out), "--resume", "--workers", "2",
                "--dashboard-address", ":0")
    assert r.returncode == 0, r.stderr
    n_missing = N_RUNS - len(walls)  # failed rows are computed again: not complete
    assert f"computed {n_missing}, reused {len(walls)}" in r.stdout
    assert _rows(out) == _rows(out_local)
    again = {x["run"]: x["wall_time_s"] for x in
             pq.read_table(out / "results.parquet").to_pylist()}
    assert all(again[k] == v for k, v in walls.items())  # kept, not recomputed

    # a changed scenario is computed again: one grid value of 4 -> 2 gains x 3 draws
    changed = tmp_path / "t2.toml"
    changed.write_text(sweep_file.read_text().replace(
        "{ start = 0.5, stop = 2.0, num = 4 }", "[0.5, 1.0, 1.5, 2.5]"))
    r = run_cli("sweep", str(changed), "--out", str(out), "--resume", "--workers", "2",
                "--dashboard-address", ":0", "--no-plots")
    assert r.returncode == 0, r.stderr
    # the 3 complete runs at x2.0 changed, and the 12 failed ones are not complete
    assert "computed 15, reused 9" in r.stdout


def test_sigterm_keep_logs_and_resume(tmp_path):
    f = tmp_path / "k.toml"
    f.write_text('base = "joint_ctc_x1"\nname = "k"\n[set]\n"master.duration" = 0.3\n'
                 '[grid]\n"controller.kv" = [15.0, 20.0, 25.0, 30.0, 35.0, 40.0]\n')
    out = tmp_path / "k"
    p = soacosim("sweep", str(f), "--out", str(out), "--workers", "1", "--keep-logs",
                 "--dashboard-address", ":0", "--no-plots")
    journal = out / "journal.jsonl"
    wait_until(lambda: journal.exists() and len(journal.read_text().splitlines()) >= 1,
               120, "1 run done", p)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 143, stderr
    assert "interrupted by SIGTERM" in stderr and "Traceback" not in stderr
    man = read_manifest(out)
    done = [r["name"] for r in man["runs"] if r["status"] == "complete"]
    assert man["status"] == "interrupted" and 1 <= len(done) < 6
    assert all(verify(out / "runs" / n) for n in done)
    assert not list((out / "runs").glob(".*tmp*"))  # the run cut short left nothing
    r = run_cli("sweep", str(f), "--out", str(out), "--resume", "--workers", "1",
                "--keep-logs", "--dashboard-address", ":0", "--no-plots")
    assert r.returncode == 0, r.stderr
    assert f"computed {6 - len(done)}, reused {len(done)}" in r.stdout
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [x["controller.kv"] for x in rows] == [15.0, 20.0, 25.0, 30.0, 35.0, 40.0]
    assert all(x["status"] == "complete" for x in rows)
    for x in rows:
        assert verify(out / "runs" / x["run"])
        summary = json.loads((out / "runs" / x["run"] / "summary.json").read_text())
        assert summary["rms_error_rad"] == x["rms_error_rad"]


# A sweep's size is counted before anything is made: each of these would need gigabytes
# (1e9 values of a range, 1e9 draws, 1e9 grid points). Each child runs under an address
# space limit, so that a sweep which does start allocating fails fast with a MemoryError
# instead of swapping the machine.
HUGE = {
    "9 axes × 10 values = 1 000 000 000 runs": "[grid]\n" + "".join(
        f'"{p}" = [{", ".join(str(v) for v in range(1, 11))}]\n' for p in (
            "controller.kp", "controller.kv", "controller.mass_factor", "plant.mass_factor",
            "master.step", "master.duration", "controller.gamma", "plant.link_mass_factor",
            "master.log_every")),
    "num = 1000000000 is too many values of one axis":
        '[grid]\n"controller.kp" = { start = 1.0, stop = 2.0, num = 1000000000 }\n',
    "2 values × 1 000 000 000 random draws = 2 000 000 000 runs":
        '[grid]\n"controller.kp" = [1.0, 2.0]\n[random]\nruns = 1000000000\n'
        '"plant.mass_factor" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
    "2 axes × 1 000 values × 1 000 random draws = 1 000 000 000 runs":
        '[grid]\n"controller.kp" = { start = 1.0, stop = 2.0, num = 1000 }\n'
        '"controller.kv" = { start = 1.0, stop = 2.0, num = 1000 }\n[random]\nruns = 1000\n'
        '"plant.mass_factor" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
}
ADDRESS_LIMIT = 1_500_000_000
API_CHILD = """
import json, sys, time, tracemalloc
from cosim.sweep import SweepError, load_sweep
tracemalloc.start()
t0 = time.perf_counter()
try:
    load_sweep(sys.argv[1])
    msg = None
except SweepError as exc:
    msg = str(exc)
print(json.dumps({"s": time.perf_counter() - t0, "peak": tracemalloc.get_traced_memory()[1],
                  "msg": msg}))
"""


def _limited(args, **kw):
    import resource
    import subprocess

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_LIMIT, ADDRESS_LIMIT))

    return subprocess.run(args, capture_output=True, text=True, timeout=120,
                          preexec_fn=limit, **kw)


@pytest.mark.parametrize("how", list(HUGE))
def test_max_runs_refuses_a_billion_run_sweep_before_allocating(how, tmp_path):
    import sys

    path = tmp_path / "huge.toml"
    path.write_text(f'base = "joint_ctc_x1"\n{HUGE[how]}')
    # The Python API: a SweepError naming the count, in well under a second, < 50 MB.
    r = _limited([sys.executable, "-c", API_CHILD, str(path)])
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    assert got["msg"] is not None and how in got["msg"], got
    assert got["msg"].startswith("sweep huge.toml: ") and "--max-runs 100000" in got["msg"]
    assert got["s"] < 1.0 and got["peak"] < 50e6, got
    # The CLI: exit 2, one line on stderr, no traceback, nothing written.
    exe = soacosim("--help").args[0]
    r = _limited([exe, "sweep", str(path), "--out", str(tmp_path / "out")])
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert how in r.stderr and not (tmp_path / "out").exists()


def test_max_runs_flag_keyword_and_non_integer_counts(sweep_file, tmp_path):
    from cosim.sweep import run_sweep

    # The 24-run test sweep under a lower limit: refused by the flag, the keyword of
    # parse_sweep / load_sweep / run_sweep, before --out is made; allowed at its size.
    out = tmp_path / "out"
    r = run_cli("sweep", str(sweep_file), "--out", str(out), "--max-runs", "23")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert ("2 values × 4 values × 3 random draws = 24 runs, over --max-runs 23"
            in r.stderr), r.stderr
    assert not out.exists()
    with pytest.raises(SweepError, match="= 24 runs, over --max-runs 23"):
        run_sweep(sweep_file, out, max_runs=23)
    assert not out.exists()
    assert len(load_sweep(sweep_file, max_runs=24).runs) == N_RUNS
    raw = {"base": "joint_ctc_x1", "grid": {"controller.kp": [1.0, 2.0, 3.0]}}
    with pytest.raises(SweepError, match=r"3 values = 3 runs, over --max-runs 2"):
        parse_sweep(raw, max_runs=2)
    with pytest.raises(SweepError, match="max_runs must be an integer >= 1"):
        parse_sweep(raw, max_runs=0)
    # A count written as a float (1e9) is named as such, not rounded or allocated.
    bad = {"start": 1.0, "stop": 2.0, "num": 1e9}
    with pytest.raises(SweepError, match=r"'controller.kp': num must be an integer .*"
                                         r"got 1000000000.0"):
        parse_sweep({"base": "joint_ctc_x1", "grid": {"controller.kp": bad}})
    with pytest.raises(SweepError, match=r"\[random\] runs .* got 1000000000.0"):
        parse_sweep({"base": "joint_ctc_x1", "random": {
            "runs": 1e9, "plant.mass_factor": {"dist": "uniform", "low": 0.8, "high": 1.2}}})
