"""The `soacosim` command line: run, thesis, diagram, fmu, analyze."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

EPILOG = """examples:
  soacosim thesis --out results/thesis --jobs 2     # the chapter-6 study, 14 runs + report
  soacosim run joint_actc_x1.5 --out results/one --plot
  soacosim diagram joint_ctc_x1 --dot > ctc.dot
  soacosim fmu build --robot irb6620 --out IRB6620.fmu
  soacosim analyze --kp 100 --kv 20 --ts 0.001 --delay 1 --out results/analysis
Shipped scenarios are found by name (see `soacosim run --list`)."""


def _cmd_run(args: argparse.Namespace) -> int:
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
                                  progress=False if args.quiet else None, formats=formats)
    except SimulationError as exc:
        print(f"soacosim run: {exc}; partial log in {args.out}/ (manifest: failed)",
              file=sys.stderr)
        return 1
    except SimulationInterrupted as exc:
        print(f"soacosim run: {exc}; partial log in {args.out}/ (manifest: interrupted)",
              file=sys.stderr)
        return interrupt_exit_code(exc)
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
    files = sorted(p.name for p in Path(args.out).iterdir())
    print(f"results in {args.out}/ ({', '.join(files)})")
    return 0


def _cmd_thesis(args: argparse.Namespace) -> int:
    from .master import SimulationError
    from .study import run_study

    if args.jobs < 1:
        print(f"soacosim thesis: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    _output_dir(args.out)
    t0 = time.perf_counter()
    try:
        out = run_study(args.out, jobs=args.jobs, plot=not args.no_plots,
                        recommended=not args.thesis_only)
    except SimulationError as exc:
        print(f"soacosim thesis: a run failed: {exc}", file=sys.stderr)
        return 1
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
    print(f"\nsimulations {out['simulation_wall_time_s']:.1f} s, total "
          f"{time.perf_counter() - t0:.1f} s; summary.json, summary.png and report.md in "
          f"{args.out}/")
    return 0 if all(out["checks"].values()) else 1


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
    p.add_argument("--plot", action="store_true", help="also write the run's figures (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("thesis", help="the thesis chapter-6 study (14 runs + report)",
                       description="Run the 14 thesis cases (joint sines x1, x1.5, x2, x0.5 "
                                   "and the ellipse x1, x1.5, x2; CTC and ACTC each) in "
                                   "parallel, plus the recommended-gain ACTC runs, and write "
                                   "summary.json, summary.png, report.md and per-run results.")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--thesis-only", action="store_true",
                   help="only the 14 thesis cases, without the recommended-gain runs")
    p.set_defaults(func=_cmd_thesis)

    p = sub.add_parser("diagram", help="print a scenario's block diagram",
                       description="Print the diagram of a scenario (blocks, ports, "
                                   "connections, evaluation order) or its Graphviz DOT.")
    p.add_argument("scenario", help="scenario file or shipped scenario name")
    p.add_argument("--dot", action="store_true", help="print Graphviz DOT instead")
    p.set_defaults(func=_cmd_diagram)

    from .robot_cli import register as register_robot
    register_robot(sub)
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
