"""The version of soacosim, one value for its four packages (plant, fmu, controllers, cosim):
the installed distribution's, or, in a source checkout that was never installed, the
`version` of pyproject.toml's [project] table."""

from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path

DISTRIBUTION = "soacosim"
PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def version_from_pyproject(path: Path = PYPROJECT) -> str:
    """The [project] table's `version` (a line `version = "..."`), read without a TOML
    parser: tomllib is not in Python 3.10's standard library."""
    try:
        text = path.read_text()
    except OSError:
        return "0+unknown"
    project = re.search(r"^\[project\]\s*$(.*?)(?=^\[|\Z)", text, re.M | re.S)
    found = project and re.search(r"^version\s*=\s*[\"']([^\"']+)[\"']", project.group(1),
                                  re.M)
    return found.group(1) if found else "0+unknown"


def version() -> str:
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return version_from_pyproject()


__version__ = version()
