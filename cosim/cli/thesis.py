"""`soacosim thesis --out DIR`: the thesis chapter-6 study on Dask, its table and checks."""

from __future__ import annotations

import argparse
import sys
import time

from .args import add_engine_flag, add_scheduler_flag, add_study_output_flags, study_interrupted

THESIS_TITLE = "CTC against adaptive CTC on the ABB IRB 6620 (thesis chapter 6)"


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim thesis` to the subcommands `sub`."""
    p = sub.add_parser("thesis", help="the thesis chapter-6 study (14 runs + report)",
                       description="Run the 14 thesis cases (joint sines x1, x1.5, x2, x0.5 "
                                   "and the ellipse x1, x1.5, x2; CTC and ACTC each) in "
                                   "parallel, plus the recommended-gain ACTC, Slotine-Li, "
                                   "payload and excitation runs, and write summary.json, "
                                   "summary.png, report.md and per-run results.")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--jobs", type=int, default=2,
                   help="local worker processes (default 2; ignored with --scheduler)")
    add_scheduler_flag(p, "a local cluster of --jobs workers")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--thesis-only", action="store_true",
                   help="only the 14 thesis cases, without the recommended-gain, "
                        "Slotine-Li, payload and excitation runs")
    p.add_argument("--inertial", action="store_true",
                   help="also the full inertial adaptation runs (ACTC and Slotine-Li with all "
                        "ten parameters of every link, 10 runs of ~25 s each: numpy only), "
                        "each checked against its masses-only peer")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="simulated time of every run (default: the scenarios' 20 s; "
                        "shorter for a quick check, the report's checks may then fail)")
    add_engine_flag(p)
    p.add_argument("--animate", action="store_true",
                   help="also write compare/<study>_x<factor>.html: CTC beside ACTC in 3D "
                        "(report.html links them; each run's own animation is there anyway)")
    add_study_output_flags(p)
    p.set_defaults(func=cmd_thesis)
    return p


def cmd_thesis(args: argparse.Namespace) -> int:
    """The `thesis` handler: the table and checks on stdout; exit 1 when a run failed or a
    check did not pass, 130 / 143 when stopped by a signal."""
    from ..studies.pool import StudyInterrupted, scheduler_address
    from ..studies.study import run_study

    if args.jobs < 1:
        print(f"soacosim thesis: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    scheduler_address(args.scheduler)  # a malformed address is refused before --out is made
    t0 = time.perf_counter()
    try:
        out = run_study(args.out, jobs=args.jobs, plot=not args.no_plots,
                        recommended=not args.thesis_only, overwrite=args.overwrite,
                        resume=args.resume, dashboard_address=args.dashboard_address,
                        duration=args.duration, scheduler=args.scheduler,
                        engine=args.engine, inertial=args.inertial)
    except StudyInterrupted as stop:
        o = stop.outcome
        return study_interrupted(
            "thesis", stop, f"{len(o['records'])} runs complete, {len(o['not_complete'])} not"
            + (f" ({', '.join(o['not_complete'])})" if o["not_complete"] else ""),
            "summary.json, report.md and manifest.json",
            args.out)
    _print_table(out)
    if args.animate:
        from ..report.html import write_report_html
        from ..results.outputs import refresh_manifest

        write_report_html(args.out, out["records"], out["checks"],
                          title=THESIS_TITLE, animate=not args.no_plots, comparisons=True)
        refresh_manifest(args.out)  # list the comparison pages too
    print(f"\nsimulations {out['simulation_wall_time_s']:.1f} s, total "
          f"{time.perf_counter() - t0:.1f} s; computed {len(out['computed'])}, reused "
          f"{len(out['reused'])}; summary.json, summary.png, report.md and report.html in "
          f"{args.out}/")
    if out["failed"]:
        for name, msg in out["failed"].items():
            print(f"soacosim thesis: run {name} failed: {msg}", file=sys.stderr)
        return 1
    return 0 if all(out["checks"].values()) else 1


def _print_table(out: dict) -> None:
    """Each run's errors, then every check of the study."""
    print(f"\n{'scenario':30s} {'RMS error [rad]':>16s} {'settled [rad]':>14s} "
          f"{'tip RMS [m]':>12s} {'saturation':>10s} {'diverged':>8s}")
    for r in out["records"]:
        tip = f"{r['tip_rms_error_m']:.3e}" if r["tip_rms_error_m"] is not None else "-"
        print(f"{r['scenario']:30s} {r['rms_error_rad']:16.3e} "
              f"{r['rms_error_settled_rad']:14.3e} {tip:>12s} {r['saturation_ratio']:10.3f} "
              f"{'yes' if r['diverged'] else 'no':>8s}")
    print()
    for name, ok in out["checks"].items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
