"""A test that needs a system program is skipped where the program is missing, naming the
Debian package, and fails under CI (tests/conftest.py): pytest runs real tests in a
subprocess with a PATH that hides the programs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HIDDEN = ("chromium", "chromedriver", "valgrind")
# one test that asks in its body, one through the browser fixture, one through the marker
TESTS = ("tests/test_docs_commands.py::test_documented_command_with_a_system_program_works",
         "tests/test_browser.py::test_two_runs_side_by_side",
         "tests/test_fmu_valgrind.py::test_valgrind_clean")


def _path_without(hidden: tuple[str, ...], where: Path) -> str:
    """A folder of links to every program on PATH but the hidden ones."""
    where.mkdir()
    for folder in os.environ.get("PATH", "").split(os.pathsep):
        if not os.path.isdir(folder):
            continue
        for entry in os.scandir(folder):
            link = where / entry.name
            if entry.name not in hidden and not link.exists() and \
                    os.access(entry.path, os.X_OK):
                link.symlink_to(entry.path)
    return str(where)


def _pytest(tmp_path: Path, **env_extra: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items()
           if k not in ("CI", "SOACOSIM_REQUIRE_SYSTEM_TOOLS")}
    env.update(PATH=_path_without(HIDDEN, tmp_path / "bin"), **env_extra)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p",
                           "no:cacheprovider", *TESTS], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def test_missing_programs_skip_naming_the_package(tmp_path):
    proc = _pytest(tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "3 skipped" in proc.stdout
    # the skip summary (-ra in pyproject) says what to install
    assert "needs chromium (Debian package chromium: sudo apt-get install chromium)" \
        in proc.stdout
    assert "needs valgrind (Debian package valgrind: " in proc.stdout


@pytest.mark.parametrize("env", [{"CI": "true"}, {"SOACOSIM_REQUIRE_SYSTEM_TOOLS": "1"}])
def test_missing_programs_fail_under_ci(tmp_path, env):
    proc = _pytest(tmp_path, **env)
    assert proc.returncode == 1, proc.stdout[-3000:]
    assert "skipped" not in proc.stdout
    assert "1 failed, 2 error" in proc.stdout  # the body's check fails, setup's errs
    assert "it is required here because CI or SOACOSIM_REQUIRE_SYSTEM_TOOLS=1 is set" \
        in proc.stdout


def test_ci_false_is_not_ci(monkeypatch):
    from conftest import system_tools_required

    monkeypatch.delenv("SOACOSIM_REQUIRE_SYSTEM_TOOLS", raising=False)
    for value, required in (("", False), ("false", False), ("0", False), ("true", True),
                            ("1", True)):
        monkeypatch.setenv("CI", value)
        assert system_tools_required() is required
