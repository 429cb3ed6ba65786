"""The `soacosim` command line: run, thesis, sweep, diagram, fmu, analyze, excitation."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

EPILOG = """examples:
  soacosim thesis --out results/thesis --jobs 2     # the chapter-6 study, 14 runs + report
  soacosim run joint_actc_x1.5 --out results/one --plot
  soacosim sweep robustness_mass --out results/robustness   # Monte Carlo on Dask
  soacosim animate results/one                      # results/one/animation.html
  soacosim diagram joint_ctc_x1 --dot > ctc.dot
  soacosim fmu build --robot irb6620 --out IRB6620.fmu
  soacosim analyze --kp 100 --kv 20 --ts 0.001 --delay 1 --out results/analysis
  soacosim excitation --robot irb6620 --out irb6620_excitation.json
Shipped scenarios are found by name (see `soacosim run --list`)."""


def _cmd_run(args: argparse.Namespace) -> int:
    from .engine import EngineUnavailable
    from .master import SimulationError, SimulationInterrupted
    from .outputs import (
        OutputError,
        OutputRefused,
        interrupt_exit_code,
        read_manifest,
        sigterm_raises,
    )
    from .result import parse_formats
    from .runner import run_scenario
    from .scenario import load, shipped

    if args.list:
        for p in shipped():
            print(p.stem)
        return 0
    if not args.scenario or not args.out:
        print("soacosim run: SCENARIO and --out DIR are required (or --list)", file=sys.stderr)
        return 2
    formats = None
    if args.format is not None:
        try:
            formats = parse_formats(args.format, "--format")
        except ValueError as exc:
            print(f"soacosim run: {exc}", file=sys.stderr)
            return 2
    sc = load(args.scenario)
    try:
        with sigterm_raises():
            _, rec = run_scenario(sc, args.out, overwrite=args.overwrite, plot=args.plot,
                                  progress=False if args.quiet else None, formats=formats,
                                  engine=args.engine)
    except SimulationError as exc:
        print(f"soacosim run: {exc}; partial log in {args.out}/ (manifest: failed)",
              file=sys.stderr)
        return 1
    except SimulationInterrupted as exc:
        print(f"soacosim run: {exc}; partial log in {args.out}/ (manifest: interrupted)",
              file=sys.stderr)
        return interrupt_exit_code(exc)
    except EngineUnavailable as exc:
        print(f"soacosim run: the native engine cannot run this: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # before or after the simulation
        man = read_manifest(args.out)
        where = f"; {args.out}/ marked interrupted" if man and man.get("status") == \
            "interrupted" else ""
        print(f"soacosim run: interrupted{where}", file=sys.stderr)
        return interrupt_exit_code(exc)
    except OutputError as exc:
        # Refused before the run (bad --out, no room): 2; writing the run failed: 1.
        text = exc.strerror or str(exc)
        print(f"soacosim run: {text}", file=sys.stderr)
        return 2 if isinstance(exc, OutputRefused) else 1
    print(json.dumps({k: v for k, v in rec.items() if k != "final_masses"}, indent=1))
    if args.animate:
        from .outputs import refresh_manifest

        _animate("soacosim run", [args.out], Path(args.out) / "animation.html")
        refresh_manifest(args.out)  # the manifest lists the page it did not know of
    files = sorted(p.name for p in Path(args.out).iterdir())
    print(f"results in {args.out}/ ({', '.join(files)})")
    return 0


def _cmd_thesis(args: argparse.Namespace) -> int:
    from .study import StudyInterrupted, run_study, scheduler_address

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
        print(f"\nsoacosim thesis: {stop}; {len(o['records'])} runs complete, "
              f"{len(o['not_complete'])} not ({', '.join(o['not_complete'])}); "
              f"summary.json, report.md and manifest.json in {args.out}/; continue with "
              f"--resume", file=sys.stderr)
        return stop.exit_code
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
    if args.animate:
        from .outputs import refresh_manifest
        from .report_html import write_report_html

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


THESIS_TITLE = "CTC against adaptive CTC on the ABB IRB 6620 (thesis chapter 6)"


def _animate(cmd: str, runs: list[Any], out: Path, **kwargs: Any) -> None:
    """write_animation, its warnings (a mesh not found, a URDF changed since the run) as
    one line each on stderr."""
    import warnings

    from .animate import write_animation

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        write_animation(runs, out, **kwargs)
    for w in caught:
        print(f"{cmd}: warning: {w.message}", file=sys.stderr)


def _cmd_animate(args: argparse.Namespace) -> int:
    if len(args.runs) > 2:
        print(f"soacosim animate: one or two RUN_DIRs, got {len(args.runs)}", file=sys.stderr)
        return 2
    if not args.fps > 0:
        print(f"soacosim animate: --fps must be > 0, got {args.fps}", file=sys.stderr)
        return 2
    runs = [Path(r) for r in args.runs]
    for r in runs:
        if not (r / "metadata.json").is_file():
            print(f"soacosim animate: {r}: not a run folder (no metadata.json; write one with "
                  "`soacosim run SCENARIO --out DIR`)", file=sys.stderr)
            return 2
    if args.out:
        out = Path(args.out)
    elif len(runs) == 1:
        out = runs[0] / "animation.html"
    else:
        a, b = (r.resolve() for r in runs)
        out = a.parent / f"{a.name}_vs_{b.name}.html"
    if out.is_dir():
        print(f"soacosim animate: --out {out}: is a directory, give a file name",
              file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    _animate("soacosim animate", runs, out, layout="overlay" if args.overlay else "side",
             fps=args.fps)
    print(f"animation in {out} ({out.stat().st_size / 1e6:.1f} MB; opens offline in a browser)")
    return 0


def _output_dir(path: str) -> None:
    """Create the output directory before any work, or say why it cannot be one."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"--out {path}: exists and is not a directory")
    p.mkdir(parents=True, exist_ok=True)


def _cmd_diagram(args: argparse.Namespace) -> int:
    from .scenario import build_diagram, load

    d, ctx = build_diagram(load(args.scenario))
    print(d.to_dot() if args.dot else d)
    d.blocks["plant"].close()
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .study import StudyInterrupted, scheduler_address
    from .sweep import load_sweep, resolve, run_sweep, shipped_sweeps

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
    sw = load_sweep(resolve(args.file))
    try:
        out = run_sweep(sw, args.out, workers=args.workers, scheduler=args.scheduler,
                        overwrite=args.overwrite, resume=args.resume, keep_logs=args.keep_logs,
                        plot=not args.no_plots, progress=not args.quiet,
                        dashboard_address=args.dashboard_address, engine=args.engine)
    except StudyInterrupted as stop:
        o = stop.outcome
        c = o["counts"]
        print(f"\nsoacosim sweep: {stop}; {c['complete']} runs complete, {c['failed']} "
              f"failed, {c['interrupted']} not computed; results.parquet, report.md and "
              f"manifest.json in {args.out}/; continue with --resume", file=sys.stderr)
        return stop.exit_code
    c = out["counts"]
    print(f"{out['runs']} runs: {c['complete']} complete, {c['failed']} failed; computed "
          f"{out['computed']}, reused {out['reused']}; {out['wall_time_s']:.1f} s")
    print(f"results in {args.out}/ (results.parquet, report.md"
          + (", " + ", ".join(out["figures"]) if out["figures"] else "") + ")")
    return 0


def _add_study_output_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--overwrite", action="store_true",
                   help="replace a non-empty output folder whole")
    g.add_argument("--resume", action="store_true",
                   help="continue a study in --out: compute only the runs that are not "
                        "complete (verified by their manifests) or whose scenario changed")
    p.add_argument("--dashboard-address", default=":8787", metavar="ADDR",
                   help="the local cluster's Dask dashboard (default :8787; ':0' any free "
                        "port)")


_ENGINE_HELP = ("the master's engine of every run: auto runs natively what it can (a block "
                "without a native kernel is called back in Python), native fails a run it "
                "cannot run natively, python is the reference loop; the logs agree to 1e-12 "
                "(docs/engine.md) [auto, or a scenario's own [master] engine where it sets "
                "one]")


def build_parser() -> argparse.ArgumentParser:
    from .argtypes import Parser

    parser = Parser(
        prog="soacosim",
        description="Co-simulation of serial robots: an SOA plant FMU with computed-torque "
                    "and adaptive controllers (thesis: Yildiz 2014, chapter 6).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("run", help="run one scenario",
                       description="Run one scenario (a TOML file or a shipped name) into a "
                                   "new folder: result.parquet (or the --format files), "
                                   "metadata.json, summary.json, manifest.json. Ctrl-C or "
                                   "SIGTERM keep the partial log (exit 130 / 143).")
    p.add_argument("scenario", nargs="?", help="scenario file or shipped scenario name")
    p.add_argument("--out", help="output directory (must not exist or be empty)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out folder whole")
    p.add_argument("--format", metavar="LIST",
                   help="result files, comma-separated: parquet, csv, mat (result.parquet, "
                        "the streamed log, is always written) [the scenario's [master] "
                        "formats: parquet]")
    p.add_argument("--engine", choices=("auto", "native", "python"), default=None,
                   help="the master's engine (overrides the scenario's [master] engine; "
                        "default auto: native where it can run)")
    p.add_argument("--plot", action="store_true", help="also write the run's figures (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios")
    p.add_argument("--animate", action="store_true",
                   help="also write animation.html (the robot in 3D, offline)")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("thesis", help="the thesis chapter-6 study (14 runs + report)",
                       description="Run the 14 thesis cases (joint sines x1, x1.5, x2, x0.5 "
                                   "and the ellipse x1, x1.5, x2; CTC and ACTC each) in "
                                   "parallel, plus the recommended-gain ACTC, Slotine-Li, "
                                   "payload and excitation runs, and write summary.json, "
                                   "summary.png, report.md and per-run results.")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--jobs", type=int, default=2,
                   help="local worker processes (default 2; ignored with --scheduler)")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run on an existing Dask cluster, e.g. tcp://host:8786 (default: "
                        "$DASK_SCHEDULER_ADDRESS, else a local cluster of --jobs workers)")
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
    p.add_argument("--engine", choices=("auto", "native", "python"), default=None,
                   help=_ENGINE_HELP)
    p.add_argument("--animate", action="store_true",
                   help="also write compare/<study>_x<factor>.html: CTC beside ACTC in 3D "
                        "(report.html links them; each run's own animation is there anyway)")
    _add_study_output_flags(p)
    p.set_defaults(func=_cmd_thesis)

    p = sub.add_parser("sweep", help="a sweep or Monte Carlo study on Dask",
                       description="Run every combination of a sweep file (TOML: a base "
                                   "scenario, [set], [grid], [random]; docs/sweeps.md) on "
                                   "Dask and write results.parquet (one row per run), "
                                   "figures and report.md.")
    p.add_argument("file", nargs="?", help="sweep file or shipped sweep name")
    p.add_argument("--out", help="output directory")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run on an existing Dask cluster, e.g. tcp://host:8786 (default: "
                        "$DASK_SCHEDULER_ADDRESS, else a local cluster)")
    p.add_argument("--keep-logs", action="store_true",
                   help="also keep each run's result folder in runs/<name>/")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped sweeps")
    p.add_argument("--engine", choices=("auto", "native", "python"), default=None,
                   help=_ENGINE_HELP)
    _add_study_output_flags(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("animate", help="3D animation of one run, or two side by side",
                       description="Write a self-contained HTML page (three.js inlined, opens "
                                   "offline) showing the robot of a run folder in 3D: links "
                                   "(its URDF meshes where it has them), joint axes, flange "
                                   "frame, desired (green) and actual (red) flange paths, "
                                   "torque bars, time and error; play/pause, time slider, "
                                   "speed. Two folders: side by side (or --overlay).")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="folder written by `soacosim run ... --out RUN_DIR` (one or two)")
    p.add_argument("--out", help="HTML file (default RUN_DIR/animation.html; for two runs "
                                 "A_vs_B.html beside A)")
    p.add_argument("--overlay", action="store_true",
                   help="two runs in one scene instead of side by side")
    p.add_argument("--fps", type=float, default=25.0,
                   help="frames per simulated second kept from the log (default 25; at most "
                        "2001 frames per run)")
    p.set_defaults(func=_cmd_animate)

    p = sub.add_parser("diagram", help="print a scenario's block diagram",
                       description="Print the diagram of a scenario (blocks, ports, "
                                   "connections, evaluation order) or its Graphviz DOT.")
    p.add_argument("scenario", help="scenario file or shipped scenario name")
    p.add_argument("--dot", action="store_true", help="print Graphviz DOT instead")
    p.set_defaults(func=_cmd_diagram)

    from .robot_cli import register as register_robot
    register_robot(sub)
    from .excitation import register as register_excitation
    register_excitation(sub)
    try:
        from fmu.cli import register as register_fmu
    except ImportError:  # pragma: no cover - fmu package without CLI
        register_fmu = None
    if register_fmu is not None:
        register_fmu(sub)
    try:
        from .analysis.cli import register as register_analysis
    except ImportError:  # pragma: no cover
        register_analysis = None
    if register_analysis is not None:
        register_analysis(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .scenario import ScenarioError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"soacosim: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `soacosim fmu info X | head`: the reader left, not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (ValueError, OSError) as exc:
        print(f"soacosim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
