"""The shape of cosim/core: the two engines share one run vocabulary (run.py, plan.py) and
never import each other's module the other way round; every optional block member a master
uses is declared in the protocol; one FMI adapter per version, and no version branch in
the FMU block."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from test_layout import ROOT, import_graph

from cosim.core import fmi, protocol
from cosim.core.fmu_block import FMUBlock
from cosim.core.native_block import NativeBlock

CORE = ROOT / "cosim" / "core"


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(ROOT)


def test_the_native_engine_does_not_import_the_master(graph):
    assert "cosim.core.master" not in graph["cosim.core.native_engine"]
    for engine in ("cosim.core.master", "cosim.core.native_engine"):
        assert {"cosim.core.run", "cosim.core.plan"} <= graph[engine], engine


@pytest.mark.parametrize("module", ["run", "plan"])
def test_the_shared_modules_import_neither_engine(graph, module):
    assert not graph[f"cosim.core.{module}"] & {"cosim.core.master",
                                                 "cosim.core.native_engine"}


def test_the_old_names_still_import():
    from cosim.core.run import SimulationError as RunError
    from cosim.master import (  # noqa: F401
        LogSink,
        Master,
        SimulationError,
        SimulationInterrupted,
        interrupted_message,
        name_bad,
        reset_error,
        simulate,
        stopped_message,
    )

    assert SimulationError is RunError


def _calls(path: Path, names: set[str]) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                node.func.id in names:
            found.append(f"{path.name}:{node.lineno}: {ast.unparse(node)}")
    return found


@pytest.mark.parametrize("module", ["master", "native_engine", "plan", "diagram"])
def test_masters_probe_blocks_only_through_the_protocol(module):
    """hasattr/getattr on a block is written `protocol.has` / `protocol.member`, which
    refuse a name the protocol does not declare."""
    assert _calls(CORE / f"{module}.py", {"hasattr", "getattr"}) == []


def test_a_probe_of_an_undeclared_member_is_refused():
    with pytest.raises(KeyError, match="not an optional member of the block protocol"):
        protocol.has(object(), "outputs_fast")
    with pytest.raises(KeyError, match="not an optional member"):
        protocol.member(object(), "estimate")
    assert protocol.member(object(), "bind_step") is None


def test_every_optional_member_has_its_protocol():
    for name, proto in protocol.OPTIONAL.items():
        assert name in proto.__annotations__ or hasattr(proto, name), name
        assert proto.__doc__, name
    assert set(protocol.REQUIRED) <= set(protocol.Block.__annotations__) | {
        "outputs", "update", "reset"}


def test_shipped_blocks_declare_what_they_have():
    for cls, members in ((FMUBlock, ("partial_outputs", "evaluator", "bind_step")),
                         (NativeBlock, ("partial_outputs",))):
        for name in members:
            assert issubclass(cls, protocol.OPTIONAL[name]), (cls, name)


def test_both_fmi_adapters_have_one_interface():
    def public(cls: type) -> set[str]:
        return {n for n in dir(cls) if not n.startswith("_")}

    assert public(fmi.Fmi2Adapter) == public(fmi.Fmi3Adapter)
    assert {"getter", "setter", "do_step", "get_state", "set_state", "terminate",
            "instantiate", "initialize", "entry_points"} <= public(fmi.Fmi2Adapter)


def test_the_fmu_block_has_no_version_branch_and_swaps_no_method():
    tree = ast.parse((CORE / "fmu_block.py").read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "FMUBlock")
    methods = {n.name for n in cls.body if isinstance(n, ast.FunctionDef)}
    bad = []
    for node in ast.walk(cls):
        if isinstance(node, (ast.If, ast.IfExp)):
            text = ast.unparse(node.test)
            if "fmi3" in text or "version" in text:
                bad.append(f"{node.lineno}: if {text}")
        if isinstance(node, ast.Assign):
            for t in node.targets:
                if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and \
                        t.value.id == "self" and t.attr in methods:
                    bad.append(f"{node.lineno}: self.{t.attr} = ...")
    assert bad == []
