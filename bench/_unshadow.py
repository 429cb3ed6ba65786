"""Imported first by every bench script, so a benchmark measures the installed package.

`python bench/fmu.py` puts bench/ first on sys.path, where bench/fmu.py and bench/cosim.py
would be imported in place of the packages `fmu` and `cosim`; the repository root (on
sys.path with `python -m` or PYTHONPATH=.) would put the source folders, which lack the
compiled extensions, in front of the installed packages. Both are dropped from sys.path.
This module's own name shadows nothing.
"""

from __future__ import annotations

import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent


def _shadows(entry: str) -> bool:
    try:
        return Path(entry or ".").resolve() in (BENCH, ROOT)
    except OSError:
        return False


sys.path[:] = [p for p in sys.path if not _shadows(p)]
