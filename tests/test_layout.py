"""The shape of the code: imports flow one way with no circle, cosim's rooms are layered, no
function is longer than a page, comments give reasons instead of tracker numbers.

The import graph is read from the sources (ast), counting imports inside functions too: a
lazy import is still a dependency a reader has to follow."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("plant", "fmu", "controllers", "cosim")

# cosim's rooms, bottom-up: a module may import its own room and the rooms before it.
COSIM_LAYERS = ("results", "core", "scenario", "report", "analysis", "studies", "cli")
# What each top-level package may import of ours (besides itself).
ALLOWED = {"plant": set(), "fmu": {"plant"}, "controllers": {"plant"},
           "cosim": {"plant", "fmu", "controllers"}}
CLI_MODULES = ("cosim.cli", "fmu.cli", "fmu.__main__", "cosim.__main__")
# The compiled extensions (nanobind): modules of ours without a .py source.
EXTENSIONS = ("plant._soa", "controllers._adaptive_native", "cosim.core._engine")
MAX_FUNCTION_LINES = 100


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    """Every Python module of the packages under `root`, by dotted name."""
    found = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            found[module_name(root, path)] = path
    for ext in EXTENSIONS:
        if ext.split(".")[0] in packages:
            found.setdefault(ext, root / (ext.replace(".", "/") + ".so"))
    return found


def _resolve(importer: str, is_package: bool, level: int, target: str | None) -> str:
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, target] if target else base)


def import_graph(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, set[str]]:
    """module -> the modules of ours it imports (at any depth of its code). `from a import b`
    counts as importing a.b when a.b is a module, else as importing a."""
    mods = modules(root, packages)
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        if not path.suffix == ".py":
            graph[name] = set()
            continue
        is_package = path.name == "__init__.py"
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = (_resolve(name, is_package, node.level, node.module) if node.level
                        else node.module or "")
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            else:
                continue
            for t in targets:
                # the longest module of ours the import names
                parts = t.split(".")
                while parts and ".".join(parts) not in mods:
                    parts.pop()
                if parts and ".".join(parts) != name:
                    edges.add(".".join(parts))
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _cosim_layer(module: str) -> int | None:
    """The room of a cosim module (0 = results ... 6 = cli); None for the package itself and
    its __main__, which sit above every room."""
    parts = module.split(".")
    if parts[0] != "cosim" or len(parts) < 2 or parts[1] not in COSIM_LAYERS:
        return None
    return COSIM_LAYERS.index(parts[1])


def layering_violations(graph: dict[str, set[str]]) -> list[str]:
    """Imports against the layering, each as 'importer -> imported (why)'."""
    bad = []
    for importer, targets in sorted(graph.items()):
        top = importer.split(".")[0]
        for t in sorted(targets):
            t_top = t.split(".")[0]
            if t_top != top and t_top not in ALLOWED[top]:
                bad.append(f"{importer} -> {t} ({top} may import only "
                           f"{sorted(ALLOWED[top]) or 'nothing of ours'})")
            if t.startswith(CLI_MODULES) and not importer.startswith(CLI_MODULES):
                bad.append(f"{importer} -> {t} (library code imports a command-line module)")
            if top == "cosim" and t_top == "cosim":
                li, lt = _cosim_layer(importer), _cosim_layer(t)
                if li is not None and (lt is None or lt > li):
                    bad.append(f"{importer} -> {t} (cosim.{COSIM_LAYERS[li]} is below "
                               f"{'the package itself' if lt is None else COSIM_LAYERS[lt]})")
    return bad


def test_the_package_modules_have_no_import_circle():
    graph = import_graph(ROOT)
    assert len(graph) > 60  # the whole code, not an empty walk
    assert cycles(graph) == []


def test_imports_follow_the_layering():
    assert layering_violations(import_graph(ROOT)) == []


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)


def test_the_checks_fail_on_a_circle_and_on_an_upward_import(tmp_path):
    """The checks can fail: the same code with one import added in a copy of the tree."""
    _write(tmp_path, {
        "plant/__init__.py": "", "plant/a.py": "from .b import x\n",
        "plant/b.py": "def f():\n    from . import a\n",       # a lazy import closes it
        "fmu/__init__.py": "", "controllers/__init__.py": "",
        "cosim/__init__.py": "", "cosim/core/__init__.py": "",
        "cosim/core/master.py": "from ..studies.pool import execute\n",  # core -> studies
        "cosim/studies/__init__.py": "", "cosim/studies/pool.py": "import plant.a\n",
        "cosim/cli/__init__.py": "",
    })
    graph = import_graph(tmp_path)
    assert cycles(graph) == [["plant.a", "plant.b"]]
    assert layering_violations(graph) == [
        "cosim.core.master -> cosim.studies.pool (cosim.core is below studies)"]
    # and the real tree with the same circle added fails too
    real = {name: set(edges) for name, edges in import_graph(ROOT).items()}
    real["cosim.results.result"].add("cosim.core.master")
    assert any("cosim.results.result" in c for c in cycles(real))
    assert any(v.startswith("cosim.results.result -> cosim.core.master")
               for v in layering_violations(real))


def test_cosim_top_level_holds_only_rooms_and_data():
    top = ROOT / "cosim"
    files = sorted(p.name for p in top.iterdir() if p.is_file())
    assert files == ["__init__.py", "__main__.py", "py.typed"]  # py.typed: PEP 561 marker
    rooms = sorted(p.name for p in top.iterdir() if (p / "__init__.py").is_file())
    assert rooms == sorted(COSIM_LAYERS)
    data = sorted(p.name for p in top.iterdir() if p.is_dir() and not (p / "__init__.py").exists()
                  and p.name != "__pycache__")
    assert set(data) <= {"scenarios", "trajectories", "sweeps", "cpp", "include", "static"}


@pytest.mark.parametrize("room", COSIM_LAYERS)
def test_every_room_says_its_job(room):
    doc = ast.get_docstring(ast.parse((ROOT / "cosim" / room / "__init__.py").read_text()))
    assert doc and len(doc.split()) >= 5


def test_no_function_is_longer_than_a_page():
    long = []
    for name, path in modules(ROOT).items():
        if path.suffix != ".py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{name}.{node.name}: {lines} lines")
    assert long == []


ISSUE_REFERENCE = re.compile(r"\bissues? #?\d+", re.IGNORECASE)


def test_comments_give_reasons_not_tracker_numbers():
    """No comment or docstring points at an issue number of a tracker outside the repo."""
    found = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*")):
            if path.suffix in (".py", ".cpp", ".hpp", ".h", ".toml", ".txt") and path.is_file():
                for i, line in enumerate(path.read_text().splitlines(), 1):
                    if ISSUE_REFERENCE.search(line):
                        found.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert found == []
