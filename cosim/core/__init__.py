"""The execution core: the block protocol, library blocks, the diagram, the Python master, the
native engine and its kernels, and the FMU block."""

import sysconfig as _sysconfig
from pathlib import Path as _Path

# From a source checkout the compiled engine (_engine) is in the installed package's folder,
# searched after this one (as in cosim/__init__.py).
_installed = _Path(_sysconfig.get_paths()["platlib"]) / "cosim" / "core"
if _installed.is_dir() and _installed.resolve() != _Path(__file__).resolve().parent:
    __path__.append(str(_installed))
