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
  soacosim animate results/one                      # results/one/animation.html
  soacosim diagram joint_ctc_x1 --dot > ctc.dot
  soacosim fmu build --robot irb6620 --out IRB6620.fmu
  soacosim analyze --kp 100 --kv 20 --ts 0.001 --delay 1 --out results/analysis
Shipped scenarios are found by name (see `soacosim run --list`)."""


def _cmd_run(args: argparse.Namespace) -> int:
    from .master import SimulationError
    from .runner import run_scenario
    from .scenario import load, shipped

    if args.list:
        for p in shipped():
            print(p.stem)
        return 0
    if not args.scenario or not args.out:
        print("soacosim run: SCENARIO and --out DIR are required (or --list)", file=sys.stderr)
        return 2
    sc = load(args.scenario)
    _output_dir(args.out)
    try:
        _, rec = run_scenario(sc, args.out, plot=args.plot,
                              progress=False if args.quiet else None)
    except SimulationError as exc:
        print(f"soacosim run: {exc}\npartial log written to {args.out}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in rec.items() if k != "final_masses"}, indent=1))
    if args.animate:
        from .animate import write_animation

        write_animation([args.out], Path(args.out) / "animation.html")
    print(f"results in {args.out}/ (result.csv, result.mat, metadata.json, summary.json"
          + (", figures" if args.plot else "") + (", animation.html" if args.animate else "")
          + ")")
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
    print(f"\n{'scenario':28s} {'RMS error [rad]':>16s} {'max error [rad]':>16s} "
          f"{'tip RMS [m]':>12s} {'saturation':>10s}")
    for r in out["records"] + out["recommended"]:
        tip = f"{r['tip_rms_error_m']:.3e}" if r["tip_rms_error_m"] is not None else "-"
        print(f"{r['scenario']:28s} {r['rms_error_rad']:16.3e} {r['max_error_rad']:16.3e} "
              f"{tip:>12s} {r['saturation_ratio']:10.3f}")
    print()
    for name, ok in out["checks"].items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    if args.animate:
        from .report_html import write_report_html

        write_report_html(args.out, out["records"] + out["recommended"], out["checks"],
                          title=THESIS_TITLE, animate=not args.no_plots, comparisons=True)
    print(f"\nsimulations {out['simulation_wall_time_s']:.1f} s, total "
          f"{time.perf_counter() - t0:.1f} s; summary.json, summary.png, report.md and "
          f"report.html in {args.out}/")
    return 0 if all(out["checks"].values()) else 1


THESIS_TITLE = "CTC against adaptive CTC on the ABB IRB 6620 (thesis chapter 6)"


def _cmd_animate(args: argparse.Namespace) -> int:
    from .animate import write_animation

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
    write_animation(runs, out, layout="overlay" if args.overlay else "side", fps=args.fps)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="soacosim",
        description="Co-simulation of serial robots: an SOA plant FMU with computed-torque "
                    "and adaptive controllers (thesis: Yildiz 2014, chapter 6).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("run", help="run one scenario",
                       description="Run one scenario (a TOML file or a shipped name) and write "
                                   "result.csv, result.mat, metadata.json and summary.json.")
    p.add_argument("scenario", nargs="?", help="scenario file or shipped scenario name")
    p.add_argument("--out", help="output directory")
    p.add_argument("--plot", action="store_true", help="also write the run's figures (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios")
    p.add_argument("--animate", action="store_true",
                   help="also write animation.html (the robot in 3D, offline)")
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
    p.add_argument("--animate", action="store_true",
                   help="also write compare/<study>_x<factor>.html: CTC beside ACTC in 3D "
                        "(report.html links them; each run's own animation is there anyway)")
    p.set_defaults(func=_cmd_thesis)

    p = sub.add_parser("animate", help="3D animation of one run, or two side by side",
                       description="Write a self-contained HTML page (three.js inlined, opens "
                                   "offline) showing the robot of a run folder in 3D: links, "
                                   "joint axes, flange frame, desired (green) and actual (red) "
                                   "flange paths, torque bars, time and error; play/pause, "
                                   "time slider, speed. Two folders: side by side (or "
                                   "--overlay).")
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

    try:
        from fmu.cli import register as register_fmu
    except ImportError:  # pragma: no cover - fmu package without CLI
        register_fmu = None
    if register_fmu is not None:
        register_fmu(sub)
    try:
        from .analysis import register as register_analysis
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
