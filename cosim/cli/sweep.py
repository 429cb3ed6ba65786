"""`soacosim sweep FILE --out DIR`: a sweep or Monte Carlo study on Dask."""

from __future__ import annotations

import argparse
import sys

from .args import (
    add_engine_flag,
    add_scheduler_flag,
    add_study_output_flags,
    positive_int,
    study_interrupted,
)


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim sweep` to the subcommands `sub`."""
    p = sub.add_parser("sweep", help="a sweep or Monte Carlo study on Dask",
                       description="Run every combination of a sweep file (TOML: a base "
                                   "scenario, [set], [grid], [random]; docs/sweeps.md) on "
                                   "Dask and write results.parquet (one row per run), "
                                   "figures and report.md.")
    p.add_argument("file", nargs="?", help="sweep file or shipped sweep name")
    p.add_argument("--out", help="output directory")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core)")
    add_scheduler_flag(p, "a local cluster")
    p.add_argument("--keep-logs", action="store_true",
                   help="also keep each run's result folder in runs/<name>/")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped sweeps")
    p.add_argument("--max-runs", type=positive_int, default=None, metavar="N",
                   help="refuse a sweep of more than N runs, counted before any is made "
                        "[100000]")
    add_engine_flag(p)
    add_study_output_flags(p)
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args: argparse.Namespace) -> int:
    """The `sweep` handler: the counts on stdout; 130 / 143 when stopped by a signal."""
    from ..studies.pool import StudyInterrupted, scheduler_address
    from ..studies.sweep import MAX_RUNS, load_sweep, resolve, run_sweep, shipped_sweeps

    if args.list:
        for p in shipped_sweeps():
            print(p.stem)
        return 0
    if not args.file or not args.out:
        print("soacosim sweep: FILE and --out DIR are required (or --list)", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"soacosim sweep: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    scheduler_address(args.scheduler)  # a malformed address is refused before --out is made
    max_runs = MAX_RUNS if args.max_runs is None else args.max_runs
    sw = load_sweep(resolve(args.file), max_runs=max_runs)
    try:
        out = run_sweep(sw, args.out, workers=args.workers, scheduler=args.scheduler,
                        overwrite=args.overwrite, resume=args.resume, keep_logs=args.keep_logs,
                        plot=not args.no_plots, progress=not args.quiet,
                        dashboard_address=args.dashboard_address, engine=args.engine,
                        max_runs=max_runs)
    except StudyInterrupted as stop:
        c = stop.outcome["counts"]
        return study_interrupted(
            "sweep", stop, f"{c['complete']} runs complete, {c['failed']} failed, "
            f"{c['interrupted']} not computed", "results.parquet, report.md and manifest.json",
            args.out)
    c = out["counts"]
    print(f"{out['runs']} runs: {c['complete']} complete, {c['failed']} failed; computed "
          f"{out['computed']}, reused {out['reused']}; {out['wall_time_s']:.1f} s")
    print(f"results in {args.out}/ (results.parquet, report.md"
          + (", " + ", ".join(out["figures"]) if out["figures"] else "") + ")")
    return 0
