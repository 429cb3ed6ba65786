"""Cost of one communication step of the IRB 6620 FMU (1 ms, default RK4 h_internal).

    python bench/fmu.py [--steps 20000] [--repeat 3] [--drift-seconds 10]
                        [--json bench/results/fmu.json]

Rows (mean over --steps steps, best of --repeat runs):
- native doStep: a C++ importer (tests/data/fmu_driver.cpp, compiled here with g++,
  dlopen only) timing fmi2DoStep alone, and setReal(6 tau) + doStep + getReal(6 q);
- ctypes: the same three calls straight through ctypes function pointers;
- fmpy FMU2Slave: the same calls through fmpy's wrappers with preallocated ctypes arrays;
- bare fmpy loop: `FMU2Slave.doStep` alone, inputs constant (no set/get).
The fmpy overhead is fmpy(set+step+get) - native(set+step+get).
- FMI 3.0 against FMI 2.0: one C++ importer (tests/data/fmu3_driver.cpp) loads both
  default FMUs' binaries and times fmi3DoStep against fmi2DoStep (and set + step + get)
  in alternating rounds of the same process; the ratio is the median of the per-round
  ratios (target <= 1.05).
Also reports the energy drift of a 10 s free swing at h_internal = 1e-3 and 1e-4.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

try:
    import _unshadow  # noqa: F401 - first: bench/fmu.py must not stand in for the fmu package
except ModuleNotFoundError:  # a spawned worker (Dask, multiprocessing) re-running this file:
    pass                     # its sys.path is the parent's, already without bench/
from fmpy import extract, read_model_description

import fmu
from fmu.runner import Session

ROOT = Path(__file__).resolve().parent.parent

H = 1e-3


def native(steps: int, tmp: Path) -> tuple[float, float]:
    import fmpy

    exe = tmp / "fmu_driver"
    subprocess.run(["g++", "-std=c++17", "-O2", f"-I{Path(fmpy.__file__).parent / 'c-code'}",
                    str(ROOT / "tests" / "data" / "fmu_driver.cpp"), "-o", str(exe), "-ldl"],
                   check=True)
    path = fmu.default_fmu()
    md = read_model_description(str(path))
    root = Path(extract(str(path), str(tmp / "native")))
    res = subprocess.run([str(exe), "bench", str(root / "binaries/linux64/soacosim_robot.so"),
                          (root / "resources").as_uri(), md.guid, str(steps), str(H)],
                         check=True, capture_output=True, text=True)
    step_ns, io_ns = map(float, res.stdout.split())
    return step_ns / 1e3, io_ns / 1e3


def fmi3_against_fmi2(rounds: int, steps: int, tmp: Path) -> dict[str, float]:
    """Median ns per step of fmi2DoStep and fmi3DoStep (alone and with set tau + get q),
    measured in alternating rounds by one native importer, and the median ratios."""
    import statistics

    import fmpy

    exe = tmp / "fmu3_driver"
    subprocess.run(["g++", "-std=c++17", "-O2", f"-I{Path(fmpy.__file__).parent / 'c-code'}",
                    str(ROOT / "tests" / "data" / "fmu3_driver.cpp"), "-o", str(exe), "-ldl"],
                   check=True)
    roots = {}
    for fmi in (2, 3):
        path = fmu.default_fmu(fmi=fmi)
        roots[fmi] = (Path(extract(str(path), str(tmp / f"fmi{fmi}"))),
                      read_model_description(str(path)).guid)
    (r2, guid2), (r3, token3) = roots[2], roots[3]
    res = subprocess.run([str(exe), "bench", str(r2 / "binaries/linux64/soacosim_robot.so"),
                          (r2 / "resources").as_uri(), guid2,
                          str(r3 / "binaries/x86_64-linux/soacosim_robot.so"),
                          str(r3 / "resources") + "/", token3, str(rounds), str(steps), str(H)],
                         check=True, capture_output=True, text=True)
    rows = [[float(x) for x in line.split()] for line in res.stdout.splitlines()]
    med = statistics.median
    return {
        "fmi2_doStep_us": med(r[0] for r in rows) / 1e3,
        "fmi3_doStep_us": med(r[2] for r in rows) / 1e3,
        "fmi2_set_step_get_us": med(r[1] for r in rows) / 1e3,
        "fmi3_set_step_get_us": med(r[3] for r in rows) / 1e3,
        "fmi3_over_fmi2_doStep": med(r[2] / r[0] for r in rows),
        "fmi3_over_fmi2_set_step_get": med(r[3] / r[1] for r in rows),
        "rounds": rounds, "steps_per_round": steps,
    }


def python_loops(steps: int) -> dict[str, float]:
    with Session(fmu.default_fmu()) as s:
        s.initialize()
        f = s.fmu
        c = f.component
        n = 6
        vr_tau = (ctypes.c_uint * n)(*s.refs(s.names("tau")))
        vr_q = (ctypes.c_uint * n)(*s.refs(s.names("q")))
        tau = (ctypes.c_double * n)()
        q = (ctypes.c_double * n)()
        t = 0.0
        out: dict[str, float] = {}

        # fmpy wrappers (status checks, optional call logging), preallocated arrays
        t0 = time.perf_counter()
        for _ in range(steps):
            f.fmi2SetReal(c, vr_tau, n, tau)
            f.fmi2DoStep(c, t, H, 1)
            f.fmi2GetReal(c, vr_q, n, q)
            t += H
        out["fmpy_set_step_get_us"] = (time.perf_counter() - t0) / steps * 1e6

        # bare fmpy loop, constant inputs
        t0 = time.perf_counter()
        for _ in range(steps):
            f.doStep(t, H)
            t += H
        out["fmpy_bare_doStep_us"] = (time.perf_counter() - t0) / steps * 1e6

        # raw ctypes function pointers (no fmpy wrapper)
        set_real, do_step, get_real = f.dll.fmi2SetReal, f.dll.fmi2DoStep, f.dll.fmi2GetReal
        set_real.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
        get_real.argtypes = set_real.argtypes
        do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        t0 = time.perf_counter()
        for _ in range(steps):
            set_real(c, vr_tau, n, tau)
            do_step(c, t, H, 1)
            get_real(c, vr_q, n, q)
            t += H
        out["ctypes_set_step_get_us"] = (time.perf_counter() - t0) / steps * 1e6
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per timing loop [20000]")
    ap.add_argument("--repeat", "--repeats", type=int, default=3,
                    help="repeats, the best is kept [3]")
    ap.add_argument("--drift-seconds", type=float, default=10.0,
                    help="length of the free swing of the energy-drift rows [10]")
    ap.add_argument("--rounds", type=int, default=200,
                    help="alternating FMI 2.0 / 3.0 rounds of 200 steps each")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "fmu.json")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeat < 1 or not args.drift_seconds > 0:
        ap.error("--steps, --repeat and --drift-seconds must be > 0")

    tmp = Path(tempfile.mkdtemp(prefix="soafmu_bench_"))
    try:
        nat = [native(args.steps, tmp) for _ in range(args.repeat)]
        step_us = min(r[0] for r in nat)
        io_us = min(r[1] for r in nat)
        py = [python_loops(args.steps) for _ in range(args.repeat)]
        best = {k: min(r[k] for r in py) for k in py[0]}
        v3 = fmi3_against_fmi2(args.rounds, 200, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    sys.path.append(str(ROOT / "tests"))   # last: nothing there shadows a package
    from test_fmu_sim import energy_drift  # the test's measurement, reused

    drift = {h: energy_drift(float(h), seconds=args.drift_seconds) for h in ("1e-3", "1e-4")}
    result = {
        "fmu": "IRB6620 (fmu.default_fmu()), RK4, h_internal = 1e-3 s, communication step 1 ms",
        "steps": args.steps,
        "drift_seconds": args.drift_seconds,
        "native_doStep_us": step_us,
        "native_set_step_get_us": io_us,
        **best,
        "fmpy_overhead_us": best["fmpy_set_step_get_us"] - io_us,
        "energy_drift_10s_relative": drift,
        "fmi3_against_fmi2": v3,
        "targets": {"native_doStep_us": 10.0, "fmpy_overhead_us": 4.0,
                    "fmi3_over_fmi2_doStep": 1.05},
    }
    rows = [
        ("native fmi2DoStep (C++ driver)", step_us),
        ("native setReal + doStep + getReal", io_us),
        ("ctypes setReal + doStep + getReal", best["ctypes_set_step_get_us"]),
        ("fmpy FMU2Slave set + step + get (ctypes arrays)", best["fmpy_set_step_get_us"]),
        ("bare fmpy doStep loop, constant inputs", best["fmpy_bare_doStep_us"]),
        ("fmpy overhead above native", result["fmpy_overhead_us"]),
    ]
    print(f"IRB 6620 FMU, 1 ms communication step, {args.steps} steps, best of {args.repeat}")
    for name, us in rows:
        print(f"  {name:<50s} {us:8.2f} us")
    print(f"  FMI 3.0 against FMI 2.0, same process, {v3['rounds']} alternating rounds "
          "(medians):")
    print(f"    fmi2DoStep {v3['fmi2_doStep_us']:.2f} us, fmi3DoStep "
          f"{v3['fmi3_doStep_us']:.2f} us, ratio {v3['fmi3_over_fmi2_doStep']:.3f}")
    print(f"    set + step + get: FMI 2.0 {v3['fmi2_set_step_get_us']:.2f} us, FMI 3.0 "
          f"{v3['fmi3_set_step_get_us']:.2f} us, ratio {v3['fmi3_over_fmi2_set_step_get']:.3f}")
    print("  targets: native doStep <= 10 us, fmpy overhead <= 4 us, FMI 3.0 / 2.0 <= 1.05")
    print(f"  energy drift, {args.drift_seconds:g} s free swing: h=1e-3 {drift['1e-3']:.2e}, "
          f"h=1e-4 {drift['1e-4']:.2e} (relative to the peak kinetic energy)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
