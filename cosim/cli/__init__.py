"""The `soacosim` command line. Each subcommand is a module of this package, named after it:
its docstring names the command, `register(sub)` adds its parser to the subcommands `sub`,
and `cmd_<command>` handles it. The argument types and the flags several commands share are
cli/args.py; the `fmu` command is fmu/cli.py's (same shape)."""

from __future__ import annotations

import argparse
import importlib
import sys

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


# The subcommands in the order `soacosim --help` lists them.
COMMANDS = ("run", "thesis", "sweep", "animate", "diagram", "robot", "excitation", "fmu",
            "analyze")


def build_parser() -> argparse.ArgumentParser:
    """The parser of every `soacosim` command."""
    from plant._version import __version__

    from .args import Parser, add_verbosity_flags

    parser = Parser(
        prog="soacosim",
        description="Co-simulation of serial robots: an SOA plant FMU with computed-torque "
                    "and adaptive controllers (thesis: Yildiz 2014, chapter 6).",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"soacosim {__version__}")
    add_verbosity_flags(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module("fmu.cli" if name == "fmu" else f"{__name__}.{name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run `soacosim` with `argv` (default: the process's); returns the exit status: 2 for
    a refused argument, scenario or file, 0 when stdout's reader left early."""
    from ..scenario import ScenarioError
    from .args import setup_logging

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    setup_logging(verbose=args.log_verbose, quiet=args.log_quiet)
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
    except KeyboardInterrupt:  # outside a command's own handling of signals
        print(f"\nsoacosim {args.command}: interrupted by SIGINT", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
