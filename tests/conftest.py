"""Session-wide fixtures, and the one rule for tests that need a system program.

A test that runs a program the Python install does not bring (Chromium and its driver,
Wine, valgrind) is skipped when the program is missing, with the Debian package that
provides it in the reason, so `pytest -q` passes on a fresh machine. Under CI (the `CI`
variable set, as `.ci/run` sets it) or with SOACOSIM_REQUIRE_SYSTEM_TOOLS=1 a missing
program fails the test instead: there it would hide a broken setup.

Declare the need with the marker `@pytest.mark.requires_program(name, package)` (checked
before the test's fixtures are built), or call `require_program(name, package)` for the
program's path; every test that takes the `browser` fixture needs Chromium and chromedriver.
"""

from __future__ import annotations

import os
import shutil

import pytest

# program -> (Debian package, folders searched after PATH: Debian keeps wine64 off PATH)
SYSTEM_PROGRAMS: dict[str, tuple[str, tuple[str, ...]]] = {
    "chromium": ("chromium", ()),
    "chromedriver": ("chromium-driver", ()),
    "wine64": ("wine64", ("/usr/lib/wine",)),
    "valgrind": ("valgrind", ()),
    "g++": ("g++", ()),
    "nm": ("binutils", ()),
    "objdump": ("binutils", ()),
}
BROWSER_PROGRAMS = ("chromium", "chromedriver")


def system_tools_required() -> bool:
    """True under CI or SOACOSIM_REQUIRE_SYSTEM_TOOLS=1: a missing program fails."""
    ci = os.environ.get("CI", "").strip().lower()
    return ci not in ("", "0", "false", "no") or \
        os.environ.get("SOACOSIM_REQUIRE_SYSTEM_TOOLS", "").strip() == "1"


def require_program(name: str, package: str | None = None) -> str:
    """The path of the system program `name` (PATH first, then its known folders); when it
    is missing, skip the test naming the Debian package, or fail under CI."""
    known_package, folders = SYSTEM_PROGRAMS.get(name, (name, ()))
    package = package or known_package
    found = shutil.which(name)
    for folder in folders:
        found = found or shutil.which(name, path=folder)
    if found:
        return found
    reason = (f"needs {name} (Debian package {package}: sudo apt-get install {package})")
    if system_tools_required():
        pytest.fail(f"{reason}; it is required here because CI or "
                    f"SOACOSIM_REQUIRE_SYSTEM_TOOLS=1 is set", pytrace=False)
    pytest.skip(reason)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "requires_program(name, package=None): the test runs a system program; "
                   "skipped when it is missing (failed under CI), see tests/conftest.py")


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Check the programs before the fixtures are built, so a skip costs nothing."""
    for mark in item.iter_markers("requires_program"):
        require_program(*mark.args, **mark.kwargs)
    if "browser" in getattr(item, "fixturenames", ()):
        for name in BROWSER_PROGRAMS:
            require_program(name)


@pytest.fixture(scope="session")
def browser():
    """One headless Chromium for every browser test (tests/browser_helpers.py)."""
    from browser_helpers import start_browser  # selenium is imported only where needed

    driver = start_browser(*(require_program(name) for name in BROWSER_PROGRAMS))
    yield driver
    driver.quit()
