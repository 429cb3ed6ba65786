"""The execution core: the block protocol, library blocks, the diagram, the Python master, the
native engine and its kernels, and the FMU block.

Bottom-up: protocol (what a block is) -> library, diagram -> run (a run's errors,
messages, stop flag, progress and log buffer) -> plan (a diagram compiled for a run) ->
native_engine (the C++ loop) -> master (the Python loop, which hands a run to the native
engine where it can); the native engine takes a Plan, never the master. fmi (one adapter
per FMI version) -> fmu_block."""

import sysconfig as _sysconfig
from pathlib import Path as _Path

# From a source checkout the compiled engine (_engine) is in the installed package's folder,
# searched after this one (as in cosim/__init__.py).
_installed = _Path(_sysconfig.get_paths()["platlib"]) / "cosim" / "core"
if _installed.is_dir() and _installed.resolve() != _Path(__file__).resolve().parent:
    __path__.append(str(_installed))
