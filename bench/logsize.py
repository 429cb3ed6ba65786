"""Benchmark: log size on disk and peak memory of one long run, per result format.

    python bench/logsize.py [--seconds 600] [--scenario joint_ctc_x1] [--hour]
                            [--cases parquet,csv,mat,in-memory] [--out FILE]

Each case runs in a fresh process (its peak RSS from os.wait4): the default format
(result.parquet streamed in row groups), the CSV and .mat options, and as the peer the
previous way (the whole log in memory, then CSV + .mat). With --hour, also an hour of
simulated time in the default format. Targets: 600 s at 1 kHz in <= 150 MB on disk and
<= 300 MB RAM, and an hour in <= 300 MB RAM too (the log streamed to disk and the metrics
computed row group by row group: memory does not grow with the run's length).
Prints a table and writes JSON (bench/results/logsize.json).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MB = 1e6
CHILD = """
import sys
from cosim.scenario import load
name, seconds, out, mode = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4]
sc = load(name).with_changes(master={"duration": seconds})
if mode == "in-memory":  # the log held whole, then written (the format before streaming)
    from cosim.master import Master
    from cosim.scenario import build_diagram
    d, ctx = build_diagram(sc)
    res = Master(d, sc["master"]["step"], log=ctx["log"], progress=False).run(seconds)
    d.blocks["plant"].close()
    res.save(out, formats=("csv", "mat"))
else:
    from cosim.runner import run_scenario
    run_scenario(sc, out, progress=False, formats=mode.split("+"))
"""
CASES = (("parquet", "default: Parquet, streamed"), ("csv", "option: CSV"),
         ("mat", "option: .mat"), ("in-memory", "peer: whole log in RAM, CSV + .mat"))


def measure(scenario: str, seconds: float, mode: str, folder: Path) -> dict[str, float]:
    """Run one case in a child process: its peak RSS, wall time and result file sizes."""
    out = folder / mode
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", CHILD, scenario, str(seconds), str(out),
                             mode], env=env, cwd=folder)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"bench/logsize.py: the {mode} run failed (status {status})")
    files = {p.name: p.stat().st_size for p in out.iterdir() if p.name.startswith("result.")}
    return {"peak_rss_mb": usage.ru_maxrss * 1024 / MB, "wall_s": wall,
            "disk_mb": sum(files.values()) / MB,
            "files_mb": {k: v / MB for k, v in sorted(files.items())}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=600.0,
                    help="simulated time of the run, s [600]; the targets are for 600")
    ap.add_argument("--scenario", default="joint_ctc_x1",
                    help="shipped scenario [joint_ctc_x1: 55 logged columns]")
    ap.add_argument("--hour", action="store_true",
                    help="also an hour of simulated time in the default format")
    ap.add_argument("--cases", default=",".join(m for m, _ in CASES),
                    help="cases to run, comma-separated [all: parquet,csv,mat,in-memory]")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "logsize.json"),
                    help="JSON output [bench/results/logsize.json]")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error(f"--seconds must be > 0, got {args.seconds}")
    chosen = [c.strip() for c in args.cases.split(",")]
    unknown = sorted(set(chosen) - {m for m, _ in CASES})
    if unknown or "parquet" not in chosen:
        ap.error(f"--cases: {', '.join(unknown) or 'parquet (the default) is required'}; "
                 f"allowed: {', '.join(m for m, _ in CASES)}")
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode, label in (c for c in CASES if c[0] in chosen):
            rows[mode] = measure(args.scenario, args.seconds, mode, Path(tmp)) | {
                "label": label, "simulated_s": args.seconds}
            (Path(tmp) / mode).rename(Path(tmp) / f"done-{mode}")  # free the name
        if args.hour:
            rows["hour"] = measure(args.scenario, 3600.0, "parquet", Path(tmp)) | {
                "label": "default, an hour of simulated time", "simulated_s": 3600.0}
    at_600 = abs(args.seconds - 600.0) < 1e-9
    res: dict = {"scenario": args.scenario, "step_s": 1e-3, "cases": rows, "targets": {}}
    peer = rows.get("in-memory")
    if peer is not None:
        res["ratio_parquet_over_peer"] = {
            "disk": rows["parquet"]["disk_mb"] / peer["disk_mb"],
            "peak_rss": rows["parquet"]["peak_rss_mb"] / peer["peak_rss_mb"]}
    if at_600:
        res["targets"]["600s_disk<=150MB"] = rows["parquet"]["disk_mb"] <= 150.0
        res["targets"]["600s_rss<=300MB"] = rows["parquet"]["peak_rss_mb"] <= 300.0
    if "hour" in rows:
        res["targets"]["hour_rss<=300MB"] = rows["hour"]["peak_rss_mb"] <= 300.0
    print(f"{args.scenario}, 1 kHz")
    print(f"{'case':40s} {'simulated [s]':>13s} {'disk [MB]':>10s} {'peak RSS [MB]':>14s} "
          f"{'wall [s]':>9s}")
    for r in rows.values():
        print(f"{r['label']:40s} {r['simulated_s']:13.0f} {r['disk_mb']:10.1f} "
              f"{r['peak_rss_mb']:14.0f} {r['wall_s']:9.1f}")
    if peer is not None:
        ratio = res["ratio_parquet_over_peer"]
        print(f"default / peer: disk {ratio['disk']:.3f}, peak RSS {ratio['peak_rss']:.2f}")
    if at_600:
        print("targets at 600 s: disk <= 150 MB, peak RSS <= 300 MB"
              + ("; an hour: peak RSS <= 300 MB" if "hour" in rows else ""))
    else:
        print("(the targets are for --seconds 600)")
    for name, ok in res["targets"].items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
