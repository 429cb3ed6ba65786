"""The Python 3.10 path: without the standard library's tomllib (new in 3.11) every module of
the four packages imports and a shipped scenario and sweep load through `tomli`, the
dependency pyproject declares for 3.10. A subprocess hides tomllib behind a meta-path
blocker and provides a `tomli` that is the real tomllib under the other name, so the test
runs on any Python the suite supports."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent('''
    import importlib, pkgutil, sys, types
    import tomllib as real

    calls = []

    class Blocker:
        def find_spec(self, name, path=None, target=None):
            if name == "tomllib" or name.startswith("tomllib."):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    del sys.modules["tomllib"]
    sys.meta_path.insert(0, Blocker())
    tomli = types.ModuleType("tomli")
    tomli.TOMLDecodeError = real.TOMLDecodeError
    tomli.load = real.load

    def loads(text, **kw):
        calls.append(len(text))
        return real.loads(text, **kw)

    tomli.loads = loads
    sys.modules["tomli"] = tomli
    try:
        import tomllib  # noqa: F401
        raise SystemExit("tomllib is not hidden")
    except ModuleNotFoundError:
        pass

    names = []
    for top in ("plant", "fmu", "controllers", "cosim"):
        pkg = importlib.import_module(top)
        names.append(top)
        for info in pkgutil.walk_packages(pkg.__path__, top + "."):
            if info.name.rsplit(".", 1)[-1] == "__main__":
                continue
            importlib.import_module(info.name)
            names.append(info.name)
    assert "tomllib" not in sys.modules, "a module imported the hidden tomllib"

    from cosim.scenario.schema import load
    from cosim.studies.sweep import load_sweep, SWEEP_DIR
    sc = load("joint_ctc_x1")
    sweep = load_sweep(sorted(SWEEP_DIR.glob("*.toml"))[0])
    assert calls, "tomli was not used"
    print(len(names), sc.data["controller"]["type"], sweep.name, sweep.base.data["name"])
''')


def test_every_module_imports_and_toml_loads_without_tomllib():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    count, controller, _sweep, base = proc.stdout.split()
    assert int(count) > 60, proc.stdout  # the four packages' modules, rooms and all
    assert controller == "ctc" and base, proc.stdout
