"""Benchmark: the sweep engine (Dask LocalCluster) against a plain process pool running the
same runs on the same number of processes, and the LocalCluster's scaling from 1 to 2
workers, in the same run.

    python bench/sweep.py [--runs 200] [--seconds 2] [--workers 2] [--repeats 1] [--out FILE]

Each run is the same 2-s ACTC scenario (joint sines, IRB 6620, 1 kHz) with its own plant
mass factor, executed by `cosim.sweep.sweep_task` - the function a sweep's Dask task runs.
Every worker process first runs one warm-up run (imports, FMU load), then the clock covers
submitting the runs until the last result is back. Targets (issue 14): Dask's throughput
within 15 % of the pool's (ratio >= 0.85) and 1 -> 2 workers >= 1.8x. Both need two free
cores: on a shared machine the load average is printed beside the numbers.
"""

from __future__ import annotations

import sys
from pathlib import Path

# `python bench/sweep.py` puts bench/ first on sys.path, where bench/cosim.py would shadow
# the installed package.
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import multiprocessing  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

from cosim.scenario import load  # noqa: E402
from cosim.studies.pool import LOCAL_CLUSTER_CONFIG, _worker_env  # noqa: E402
from cosim.sweep import sweep_task  # noqa: E402


def scenarios(n: int, seconds: float) -> list[dict]:
    base = load("joint_actc-scaled_x1.5")
    return [base.with_changes(master={"duration": seconds},
                              plant={"mass_factor": 0.8 + 0.4 * i / max(1, n - 1)}).data
            for i in range(n)]


def _task(data: dict) -> str:
    row = sweep_task(data, None, None, None)["row"]
    if row["status"] != "complete":
        raise RuntimeError(row["error"])
    return row["worker"] or str(os.getpid())


def run_pool(datas: list[dict], workers: int) -> float:
    ctx = multiprocessing.get_context("spawn")  # as Dask's workers: fresh interpreters
    os.environ["OMP_NUM_THREADS"] = "1"
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        list(pool.map(_task, datas[:workers]))  # warm-up, one per process (best effort)
        t0 = time.perf_counter()
        list(pool.map(_task, datas))
        return time.perf_counter() - t0


def run_dask(datas: list[dict], workers: int) -> float:
    import dask
    from distributed import Client, LocalCluster, as_completed

    # the engine's cluster (cosim.studies.pool.execute): its scheduler settings and worker env
    with dask.config.set(LOCAL_CLUSTER_CONFIG), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                         dashboard_address=":0", silence_logs=logging.ERROR,
                         env=_worker_env()) as cluster, Client(cluster) as client:
        addrs = list(client.scheduler_info()["workers"])
        warm = [client.submit(_task, datas[0], key=("warm", i), workers=[a], pure=False)
                for i, a in enumerate(addrs)]
        client.gather(warm)
        t0 = time.perf_counter()
        futs = [client.submit(_task, d, key=("bench", i), pure=False)
                for i, d in enumerate(datas)]
        for f in as_completed(futs):
            f.result()
        return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated time per run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "sweep.json"))
    a = ap.parse_args()
    if a.runs < 1 or a.seconds <= 0 or a.workers < 1 or a.repeats < 1:
        print("bench/sweep.py: --runs, --seconds, --workers and --repeats must be > 0",
              file=sys.stderr)
        return 2
    datas = scenarios(a.runs, a.seconds)
    t = {"pool": [], "dask": [], "dask_1": []}
    load_before = os.getloadavg()
    for _ in range(a.repeats):
        t["pool"].append(run_pool(datas, a.workers))
        t["dask"].append(run_dask(datas, a.workers))
        t["dask_1"].append(run_dask(datas, 1))
    med = {k: statistics.median(v) for k, v in t.items()}
    ratio = med["pool"] / med["dask"]  # Dask throughput over the pool's
    scaling = med["dask_1"] / med["dask"]
    print(f"{a.runs} runs of {a.seconds:g} s (ACTC, IRB 6620, 1 kHz), median of {a.repeats}; "
          f"load average before: {load_before[0]:.1f} on {os.cpu_count()} cores\n")
    print("| engine | workers | wall [s] | runs/s |\n|---|---|---|---|")
    for k, w in (("pool", a.workers), ("dask", a.workers), ("dask_1", 1)):
        name = "process pool" if k == "pool" else "Dask LocalCluster"
        print(f"| {name} | {w} | {med[k]:.2f} | {a.runs / med[k]:.2f} |")
    print(f"\nDask / pool throughput: {ratio:.3f} (target >= 0.85); scaling 1 -> "
          f"{a.workers} workers: {scaling:.2f}x (target >= 1.8)")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"runs": a.runs, "seconds": a.seconds, "workers": a.workers,
                               "repeats": a.repeats, "wall_s": t, "median_s": med,
                               "dask_over_pool_throughput": ratio, "scaling": scaling,
                               "load_average_before": load_before}, indent=1) + "\n")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
