"""The conventions a Python user expects: one version for the four packages and the command,
the library's messages through `logging` (prints only in the command line), one progress
bar (tqdm), and `py.typed` in every package."""

from __future__ import annotations

import ast
import fnmatch
import inspect
import logging
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import controllers
import cosim
import fmu
import plant
from plant import _version

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("plant", "fmu", "controllers", "cosim")


def test_one_version_everywhere():
    expected = metadata.version("soacosim")
    assert plant.__version__ == fmu.__version__ == controllers.__version__ \
        == cosim.__version__ == expected
    for cmd in ([str(Path(sys.executable).with_name("soacosim"))], [sys.executable, "-m", "cosim"]):
        proc = subprocess.run([*cmd, "--version"], capture_output=True, text=True, cwd=ROOT)
        assert proc.returncode == 0 and proc.stdout.strip() == f"soacosim {expected}", proc


def test_a_source_checkout_without_metadata_reads_pyproject(monkeypatch, tmp_path):
    def missing(name):
        raise metadata.PackageNotFoundError(name)

    installed = metadata.version("soacosim")
    monkeypatch.setattr(_version.metadata, "version", missing)
    # without metadata the version is the pyproject.toml's beside the package (a checkout's)
    assert _version.version() == _version.version_from_pyproject()
    repo = Path(__file__).resolve().parents[1] / "pyproject.toml"
    assert _version.version_from_pyproject(repo) == installed
    other = tmp_path / "pyproject.toml"
    other.write_text('[tool.x]\nversion = "9"\n[project]\nname = "soacosim"\n'
                     'version = "1.2.3"\n[tool.y]\nversion = "8"\n')
    assert _version.version_from_pyproject(other) == "1.2.3"
    assert _version.version_from_pyproject(tmp_path / "none.toml") == "0+unknown"


def _prints(text: str, name: str) -> list[str]:
    """`print(...)` calls outside a function named main (a script's command line)."""
    found = []

    def walk(node: ast.AST, in_main: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = in_main or (isinstance(child, ast.FunctionDef) and child.name == "main")
            if isinstance(child, ast.Call) and isinstance(child.func, ast.Name) and \
                    child.func.id == "print" and not inside:
                found.append(f"{name}:{child.lineno}")
            walk(child, inside)

    walk(ast.parse(text), False)
    return found


def _is_cli(path: Path) -> bool:
    rel = path.relative_to(ROOT).as_posix()
    return rel.startswith("cosim/cli/") or rel == "fmu/cli.py" or path.name == "__main__.py"


def test_the_library_logs_and_only_the_command_line_prints():
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py")) if not _is_cli(p)]
    assert len(files) > 50
    assert [hit for p in files
            for hit in _prints(p.read_text(), str(p.relative_to(ROOT)))] == []


def test_the_check_finds_a_print():
    text = "def f():\n    print(1)\n\n\ndef main():\n    print(2)\n"
    assert _prints(text, "x.py") == ["x.py:2"]


@pytest.mark.parametrize(("module", "function"), [("cosim.studies.study", "run_study"),
                                                  ("cosim.studies.sweep", "run_sweep"),
                                                  ("cosim.studies.pool", "execute")])
def test_progress_lines_go_to_the_module_logger_by_default(module, function):
    mod = __import__(module, fromlist=[function])
    default = inspect.signature(getattr(mod, function)).parameters["echo"].default
    assert default == logging.getLogger(module).info


def test_the_command_shows_library_messages_as_it_printed_them(capsys):
    from cosim.cli.args import LIBRARY_LOGGERS, ConsoleHandler, setup_logging

    log = logging.getLogger("cosim.studies.study")
    try:
        setup_logging()
        setup_logging()  # a second main() in the process: still one handler
        assert sum(isinstance(h, ConsoleHandler) for h in logging.getLogger("cosim").handlers) == 1
        log.info("[1/2] joint_ctc_x1: rms error 1e-4 rad")
        log.debug("hidden")
        log.warning("a lost worker")
        out, err = capsys.readouterr()
        assert out == "[1/2] joint_ctc_x1: rms error 1e-4 rad\n"
        assert err == "soacosim: warning: a lost worker\n"
        setup_logging(quiet=True)
        log.info("per-run line")
        assert capsys.readouterr() == ("", "")
        setup_logging(verbose=True)
        logging.getLogger("plant.urdf").debug("detail")
        # notes of the library outside a study's progress go to stderr: a command's own
        # stdout (soacosim run's JSON record) stays parseable
        assert capsys.readouterr() == ("", "detail\n")
        logging.getLogger("cosim.scenario.build").info("a note")
        assert capsys.readouterr() == ("", "a note\n")
    finally:
        for name in LIBRARY_LOGGERS:
            lg = logging.getLogger(name)
            for h in [h for h in lg.handlers if isinstance(h, ConsoleHandler)]:
                lg.removeHandler(h)
            lg.setLevel(logging.NOTSET)


def test_global_verbosity_flags_parse():
    from cosim.cli import build_parser

    p = build_parser()
    args = p.parse_args(["-q", "run", "--list"])
    assert args.log_quiet and not args.log_verbose
    args = p.parse_args(["--verbose", "sweep", "--list", "--quiet"])
    assert args.log_verbose and args.quiet  # the sweep's own --quiet (no bar) stays its own
    with pytest.raises(SystemExit):
        p.parse_args(["-q", "-v", "run", "--list"])


def test_the_run_bar_is_tqdm_and_moves_every_percent(capsys):
    from cosim.core.run import Progress, progress_bar

    bar = Progress(1000, "simulating")
    moves = []
    update = bar.bar.update
    bar.bar.update = lambda n: (moves.append(n), update(n))
    for k in range(1001):
        bar(k)
    err = capsys.readouterr().err
    assert type(bar.bar).__module__.startswith("tqdm")
    assert "simulating" in err and "1000/1000" in err
    assert len(moves) == 101 and sum(moves) == 1000
    assert progress_bar(None, 10**6) is None  # stderr is not a terminal here
    assert isinstance(progress_bar(True, 10), Progress)
    assert progress_bar(False, 10**6) is None


def test_every_package_is_typed_and_the_wheel_keeps_the_marker():
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["scikit-build"]
    assert set(conf["wheel"]["packages"]) == set(PACKAGES)
    excluded = [p for p in conf["wheel"]["exclude"] if not p.startswith("!")]
    for pkg in PACKAGES:
        assert (ROOT / pkg / "py.typed").is_file()
        assert not any(fnmatch.fnmatch(f"{pkg}/py.typed", pat) for pat in excluded)
