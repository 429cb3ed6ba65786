"""Benchmark: the CTC closed loop on the IRB 6620 through the master, against the bare
fmpy FMU2Slave loop on the same FMU with constant inputs, in the same run.

    python bench/cosim.py [--seconds 10] [--repeats 5] [--thesis [--thesis-cases A,B]]
                          [--out FILE]

Prints a table and writes JSON. Targets (issue 5): full loop <= 3x the bare loop, and
>= 50x faster than real time; with --thesis, the whole study with --jobs 2 in <= 30 s
for the simulations and <= 60 s with every figure and the report.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

try:
    import _unshadow  # noqa: F401 - first: bench/cosim.py must not stand in for the cosim package
except ModuleNotFoundError:  # a spawned worker (Dask, multiprocessing) re-running this file:
    pass                     # its sys.path is the parent's, already without bench/
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

import fmu as fmu_pkg
from cosim.master import Master
from cosim.scenario import build_diagram, load

H = 1e-3


def bare_loop(path: Path, seconds: float) -> float:
    """fmi2SetReal + fmi2DoStep + fmi2GetReal (q, qd) per step through FMU2Slave's own
    methods with preallocated ctypes arrays, constant torque. Returns wall time, s."""
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bare")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    n = sum(1 for v in md.modelVariables if v.name.startswith("tau["))
    tau_vr = (ctypes.c_uint * n)(*[vr[f"tau[{i}]"] for i in range(1, n + 1)])
    out_vr = (ctypes.c_uint * (2 * n))(*([vr[f"q[{i}]"] for i in range(1, n + 1)]
                                         + [vr[f"qd[{i}]"] for i in range(1, n + 1)]))
    tau = (ctypes.c_double * n)(*([0.0, 700.0, 700.0, 14.0, 11.0, 0.0][:n]))
    out = (ctypes.c_double * (2 * n))()
    steps = int(round(seconds / H))
    comp = s.component
    t0 = time.perf_counter()
    for k in range(steps):
        s.fmi2SetReal(comp, tau_vr, n, tau)
        s.fmi2DoStep(comp, k * H, H, 1)
        s.fmi2GetReal(comp, out_vr, 2 * n, out)
    wall = time.perf_counter() - t0
    s.terminate()
    s.freeInstance()
    return wall


def full_loop(seconds: float) -> tuple[float, float]:
    """The shipped CTC scenario (trajectory, PD outer loop, model inner loop, torque limit,
    plant FMU) through the master, every signal logged. Returns (run wall, setup wall)."""
    t0 = time.perf_counter()
    sc = load("joint_ctc_x1").with_changes(master={"duration": seconds})
    d, ctx = build_diagram(sc)
    master = Master(d, H, log=ctx["log"], progress=False)
    t1 = time.perf_counter()
    master.run(seconds)
    t2 = time.perf_counter()
    d.blocks["plant"].close()
    return t2 - t1, t1 - t0


def thesis_timing(cases: list[str] | None = None) -> dict[str, float]:
    from cosim.study import run_study

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = run_study(Path(tmp) / "noplots", jobs=2, plot=False, recommended=False,
                      cases=cases, echo=lambda *_: None)
        out["thesis_simulations_s"] = time.perf_counter() - t0
        out["thesis_sim_inner_s"] = r["simulation_wall_time_s"]
        t0 = time.perf_counter()
        run_study(Path(tmp) / "plots", jobs=2, plot=True, recommended=False, cases=cases,
                  echo=lambda *_: None)
        out["thesis_with_figures_s"] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated time per run [10]")
    ap.add_argument("--repeats", type=int, default=5, help="repeats; medians are quoted [5]")
    ap.add_argument("--thesis", action="store_true", help="also time the whole thesis study")
    ap.add_argument("--thesis-cases", default=None, metavar="A,B",
                    help="time only these thesis cases (comma-separated scenario names) "
                         "instead of all 14; the targets then do not apply")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "cosim.json"),
                    help="JSON output [bench/results/cosim.json]")
    args = ap.parse_args(argv)
    if not args.seconds > 0 or args.repeats < 1:
        ap.error("--seconds and --repeats must be > 0")
    cases = args.thesis_cases.split(",") if args.thesis_cases else None
    if cases:
        from cosim.thesis import THESIS_CASES

        unknown = [c for c in cases if c not in THESIS_CASES]
        if unknown:
            ap.error(f"--thesis-cases: not thesis cases: {', '.join(unknown)}; "
                     f"allowed: {', '.join(THESIS_CASES)}")
    path = fmu_pkg.default_fmu()
    bare, full, setup = [], [], []
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        bare.append(bare_loop(path, args.seconds))
        f, s = full_loop(args.seconds)
        full.append(f)
        setup.append(s)
    steps = args.seconds / H
    mb, mf = statistics.median(bare), statistics.median(full)
    res = {
        "simulated_s": args.seconds, "step_s": H, "repeats": args.repeats,
        "bare_fmpy_loop_s": mb, "full_diagram_s": mf, "diagram_setup_s": statistics.median(setup),
        "bare_us_per_step": 1e6 * mb / steps, "full_us_per_step": 1e6 * mf / steps,
        "ratio_full_over_bare": mf / mb, "realtime_factor_full": args.seconds / mf,
        "targets": {"ratio_full_over_bare<=3": mf / mb <= 3.0,
                    "realtime_factor>=50": args.seconds / mf >= 50.0},
    }
    print(f"{'loop':34s} {'median wall [s]':>16s} {'us/step':>9s} {'x real time':>12s}")
    print(f"{'bare fmpy FMU2Slave, const. input':34s} {mb:16.3f} {res['bare_us_per_step']:9.1f} "
          f"{args.seconds / mb:12.0f}")
    print(f"{'full CTC diagram (master)':34s} {mf:16.3f} {res['full_us_per_step']:9.1f} "
          f"{args.seconds / mf:12.0f}")
    print(f"ratio full / bare = {mf / mb:.2f} (target <= 3), real-time factor "
          f"{args.seconds / mf:.0f}x (target >= 50x); setup {res['diagram_setup_s']:.2f} s")
    if args.thesis:
        th = thesis_timing(cases)
        res.update(th)
        res["thesis_cases"] = cases or "all 14"
        if cases is None:
            res["targets"]["thesis_simulations<=30s"] = th["thesis_simulations_s"] <= 30.0
            res["targets"]["thesis_with_figures<=60s"] = th["thesis_with_figures_s"] <= 60.0
        runs = f"{len(cases)} of the 14 runs" if cases else "14 runs"
        targets = ("(targets: all 14 runs only)", "") if cases else ("(target <= 30)",
                                                                      "(target <= 60)")
        print(f"thesis study, {runs}, --jobs 2: simulations {th['thesis_simulations_s']:.1f} s "
              f"{targets[0]}, with figures and report {th['thesis_with_figures_s']:.1f} s "
              f"{targets[1]}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
