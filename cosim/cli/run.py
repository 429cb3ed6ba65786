"""`soacosim run SCENARIO --out DIR`: one scenario into its run folder."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .animate import animate_quietly
from .args import add_engine_flag


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim run` to the subcommands `sub`."""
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
    add_engine_flag(p, "the master's engine (overrides the scenario's [master] engine; "
                       "default auto: native where it can run)")
    p.add_argument("--plot", action="store_true", help="also write the run's figures (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios")
    p.add_argument("--animate", action="store_true",
                   help="also write animation.html (the robot in 3D, offline)")
    p.set_defaults(func=cmd_run)
    return p


def cmd_run(args: argparse.Namespace) -> int:
    """The `run` handler: the run's summary on stdout; exit 1 when it failed, 2 when refused,
    130 / 143 when stopped by a signal."""
    from ..core.fmi import FMUError
    from ..core.master import SimulationError, SimulationInterrupted
    from ..core.native_engine import EngineUnavailable
    from ..results.outputs import (
        OutputError,
        OutputRefused,
        interrupt_exit_code,
        read_manifest,
        sigterm_raises,
    )
    from ..results.result import parse_formats
    from ..scenario import load, shipped
    from ..studies.runner import run_scenario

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
        cause = exc.__cause__
        if isinstance(cause, FMUError) and cause.setup:  # a bad FMU or start: refused
            print(f"soacosim run: {cause}", file=sys.stderr)
            return 2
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
        from ..results.outputs import refresh_manifest

        animate_quietly("soacosim run", [args.out], Path(args.out) / "animation.html")
        refresh_manifest(args.out)  # the manifest lists the page it did not know of
    files = sorted(p.name for p in Path(args.out).iterdir())
    print(f"results in {args.out}/ ({', '.join(files)})")
    return 0
