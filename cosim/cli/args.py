"""What the `soacosim` subcommands share: argument types, the parser class with one-line
errors, and the flags and messages of the multi-run commands (thesis, sweep). Each command's
own flags are in its module; the `soacosim` parser is assembled in cli/__init__.py.

A bad value is refused while parsing, before any work, with one line on stderr that names
the flag and the allowed values, and exit code 2 (argparse's own usage block is not
printed: `--help` shows it).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from typing import Any, NoReturn


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error: `prog: error: message (see prog --help)`."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _number(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _number(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _integer(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= {low}, got "
                                         f"{text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be a whole number >= {low}, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    return _integer(text, 0)


def positive_int(text: str) -> int:
    return _integer(text, 1)


def numbers(text: str) -> list[float]:
    """Finite numbers separated by commas (or spaces)."""
    parts = [p for p in text.replace(",", " ").split() if p]
    if not parts:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of numbers: {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of numbers: {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be finite numbers, got {text!r}")
    return values


def positive_numbers(text: str) -> list[float]:
    """Finite numbers > 0 separated by commas."""
    values = numbers(text)
    if any(v <= 0.0 for v in values):
        raise argparse.ArgumentTypeError(f"must be numbers > 0, got {text!r}")
    return values


def add_study_output_flags(p: argparse.ArgumentParser) -> None:
    """--overwrite | --resume and --dashboard-address of the multi-run commands."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--overwrite", action="store_true",
                   help="replace a non-empty output folder whole")
    g.add_argument("--resume", action="store_true",
                   help="continue a study in --out: compute only the runs that are not "
                        "complete (verified by their manifests) or whose scenario changed")
    p.add_argument("--dashboard-address", default=":8787", metavar="ADDR",
                   help="the local cluster's Dask dashboard (default :8787; ':0' any free "
                        "port)")


ENGINES = ("auto", "native", "python")  # the master's engines (cosim.Master)
ENGINE_HELP = ("the master's engine of every run: auto runs natively what it can (a block "
               "without a native kernel is called back in Python), native fails a run it "
               "cannot run natively, python is the reference loop; the logs agree to 1e-12 "
               "(docs/engine.md) [auto, or a scenario's own [master] engine where it sets "
               "one]")


def add_engine_flag(p: argparse.ArgumentParser, help_text: str = ENGINE_HELP) -> None:
    """--engine: the master's engine of the command's runs (None: each scenario's own)."""
    p.add_argument("--engine", choices=ENGINES, default=None, help=help_text)


def add_scheduler_flag(p: argparse.ArgumentParser, local: str) -> None:
    """--scheduler ADDR of the multi-run commands; `local` says what runs without one."""
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run on an existing Dask cluster, e.g. tcp://host:8786 (default: "
                        f"$DASK_SCHEDULER_ADDRESS, else {local})")


def study_interrupted(command: str, stop: Any, kept: str, files: str, out: str) -> int:
    """A multi-run command stopped by SIGINT or SIGTERM (`stop`, a StudyInterrupted): one
    line on stderr saying what is `kept` and which `files` are in `out`, and how to go on;
    returns the exit code (130 or 143)."""
    print(f"\nsoacosim {command}: {stop}; {kept}; {files} in {out}/; continue with --resume",
          file=sys.stderr)
    return stop.exit_code


# ------------------------------------------------------------------ library messages
# The packages whose module loggers (logging.getLogger(__name__)) the command shows.
LIBRARY_LOGGERS = ("plant", "fmu", "controllers", "cosim")


# The logger whose info lines are a command's progress report on stdout.
PROGRESS_LOGGER = "cosim.studies"


class ConsoleHandler(logging.Handler):
    """The library's log records as the commands printed them before they logged: a study's
    or sweep's progress lines (info from cosim.studies) as the bare message on stdout, other
    info and debug notes bare on stderr (so a command's own stdout, such as `soacosim run`'s
    JSON record, stays parseable), warnings and errors on stderr after `soacosim: warning:`.
    The streams are looked up at each record, so a redirected or captured stream receives
    them."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = self.format(record)
            if record.levelno >= logging.WARNING:
                sys.stderr.write(f"soacosim: {record.levelname.lower()}: {text}\n")
            elif not record.name.startswith(PROGRESS_LOGGER):
                sys.stderr.write(text + "\n")
            else:
                sys.stdout.write(text + "\n")
                sys.stdout.flush()  # in order with the command's own prints
        except BrokenPipeError:  # the reader left: main() ends quietly, as for a print
            raise
        except Exception:  # noqa: BLE001 - logging's contract: report, never raise
            self.handleError(record)


def add_verbosity_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", dest="log_verbose", action="store_true",
                   help="also show the library's debug messages")
    g.add_argument("-q", "--quiet", dest="log_quiet", action="store_true",
                   help="only warnings and errors (no per-run lines of a study or sweep)")


def setup_logging(verbose: bool = False, quiet: bool = False) -> ConsoleHandler:
    """One ConsoleHandler on each package logger (replacing an earlier call's, so main()
    can run many times in one process) at INFO, DEBUG with -v, WARNING with -q."""
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    handler = ConsoleHandler(level)
    for name in LIBRARY_LOGGERS:
        logger = logging.getLogger(name)
        for old in [h for h in logger.handlers if isinstance(h, ConsoleHandler)]:
            logger.removeHandler(old)
        logger.addHandler(handler)
        logger.setLevel(level)
    return handler
