"""soacosim cosim: the block protocol, diagrams, the fixed-step master, scenarios, CLI.

The package is layered; each sub-package may import only the ones before it:

    results   the log (Result, Parquet), run folders, manifests, atomic outputs
    core      the block protocol, library blocks, diagram, Python master, native engine,
              FMU block
    scenario  scenario files: their schema and checks, and the diagram built from them
    report    metrics, figures, the HTML report and the 3D animation
    analysis  linear loop analysis (python-control)
    studies   one run end to end, the Dask pool, the thesis study, sweeps
    cli       the `soacosim` command, one module per subcommand
"""

import importlib
import importlib.abc
import importlib.util
import sys
import sysconfig as _sysconfig
from pathlib import Path as _Path
from typing import Any

# Run from a source checkout, this folder lacks the compiled engine (cosim.core._engine) and
# the installed header (include/): the installed package's folder supplies them, searched
# after this one (as in plant/__init__.py).
_installed = _Path(_sysconfig.get_paths()["platlib"]) / __name__
if _installed.is_dir() and _installed.resolve() != _Path(__file__).resolve().parent:
    __path__.append(str(_installed))

# Modules that lived at the top of cosim/ before it was split into rooms: user code and
# documented commands (`python -m cosim.native_kernels --include`) keep working under the old
# names, which resolve to the very same module objects (so patching one patches the other).
MOVED = {
    "block": "cosim.core.protocol",
    "blocks": "cosim.core.library",
    "diagram": "cosim.core.diagram",
    "master": "cosim.core.master",
    "engine": "cosim.core.native_engine",
    "native_block": "cosim.core.native_block",
    "native_kernels": "cosim.core.native_kernels",
    "fmu_block": "cosim.core.fmu_block",
    "_engine": "cosim.core._engine",
    "result": "cosim.results.result",
    "outputs": "cosim.results.outputs",
    "metrics": "cosim.report.metrics",
    "plots": "cosim.report.figures",
    "report_html": "cosim.report.html",
    # (cosim.animate, the animation module once, is the function `animate` below now:
    # the module is cosim.report.animate.)
    "study": "cosim.studies.study",
    "thesis": "cosim.studies.thesis",
    "sweep": "cosim.studies.sweep",
    "runner": "cosim.studies.runner",
    "excitation": "cosim.scenario.trajectory_files",
    "argtypes": "cosim.cli.args",
    "robot_cli": "cosim.cli.robot",
    "analysis.cli": "cosim.cli.analyze",
}


class _MovedLoader(importlib.abc.Loader):
    """Loads an old module name as the module it moved to (and runs it for `python -m`)."""

    def __init__(self, target: str) -> None:
        self.target = target

    def create_module(self, spec):  # noqa: ANN001, ANN201 - importlib's signature
        module = importlib.import_module(self.target)
        self.spec = module.__spec__  # importlib then sets __spec__ to the old name's spec
        return module

    def exec_module(self, module) -> None:  # noqa: ANN001 - already executed under its name
        module.__spec__ = self.spec  # its own: relative imports inside it stay consistent

    def get_code(self, fullname: str):  # noqa: ANN201 - runpy asks for it with `python -m`
        spec = importlib.util.find_spec(self.target)
        return spec.loader.get_code(self.target)


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path, target=None):  # noqa: ANN001, ANN201
        old = fullname.removeprefix(f"{__name__}.")
        if fullname.startswith(f"{__name__}.") and old in MOVED:
            target = importlib.util.find_spec(MOVED[old])
            return importlib.util.spec_from_loader(fullname, _MovedLoader(MOVED[old]),
                                                   origin=target.origin if target else None)
        return None


if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedFinder())

from plant._version import __version__ as __version__

from .core.diagram import Diagram, DiagramError
from .core.library import Cast, Constant, UnitDelay
from .core.master import Master, SimulationError, SimulationInterrupted, simulate
from .core.native_block import NativeBlock
from .core.protocol import Block, Port
from .results.result import Result


def animate(source: Any, **options: Any) -> Any:
    """The 3D animation of a run, shown inline in Jupyter; `.save(path)` writes the page.
    `source`: a run folder or a Result (in memory: pass `robot=` or `fmu=`). See
    cosim.report.animate.animate (imported when first called: `import cosim` stays light)."""
    from .report.animate import animate as _animate

    return _animate(source, **options)


__all__ = ["Block", "Cast", "Constant", "Diagram", "DiagramError", "Master", "NativeBlock", "Port",
           "Result", "SimulationError", "SimulationInterrupted", "UnitDelay", "animate",
           "simulate"]
