"""The shape of the `soacosim` command line: one module a subcommand, each naming its command,
then `register(sub)`, then its `cmd_*` handler; the flags the multi-run commands share come
from one place; a study and a sweep put a run into its folder with the same function."""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CLI = ROOT / "cosim" / "cli"
SHARED = ("__init__", "args")  # the parser's assembly; the argument types and shared flags


def command_modules() -> list[str]:
    return sorted(p.stem for p in CLI.glob("*.py") if p.stem not in SHARED)


def test_every_module_of_the_cli_is_a_listed_command():
    from cosim.cli import COMMANDS

    assert set(command_modules()) == set(COMMANDS) - {"fmu"}  # fmu's is fmu/cli.py


@pytest.mark.parametrize("name", command_modules())
def test_a_command_module_names_its_command_then_registers_then_handles_it(name):
    tree = ast.parse((CLI / f"{name}.py").read_text())
    assert (ast.get_docstring(tree) or "").startswith(f"`soacosim {name}")
    functions = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
    assert functions[:1] == ["register"]
    assert functions[1].startswith("cmd_"), functions


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command words, parser) of every command that runs (the parsers without subcommands)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for word, sub in action.choices.items():
                yield from _leaves(sub, (*path, word))
            return
    yield path, parser


def test_every_command_is_handled_by_a_cmd_function_of_its_own_module():
    from cosim.cli import COMMANDS, build_parser

    leaves = list(_leaves(build_parser()))
    assert {path[0] for path, _ in leaves} == set(COMMANDS)
    for path, parser in leaves:
        func = parser.get_default("func")
        assert func.__name__.startswith("cmd_"), path
        assert func.__module__ == ("fmu.cli" if path[0] == "fmu" else f"cosim.cli.{path[0]}")


def test_the_multi_run_commands_share_their_flags():
    from cosim.cli import build_parser

    leaves = dict(_leaves(build_parser()))
    flags = ("--engine", "--overwrite", "--resume", "--dashboard-address")

    def helps(command: str) -> dict[str, str]:
        return {a.option_strings[0]: a.help for a in leaves[(command,)]._actions
                if a.option_strings and a.option_strings[0] in flags}

    assert helps("thesis") == helps("sweep") and set(helps("thesis")) == set(flags)


def test_a_study_and_a_sweep_put_a_run_into_its_folder_the_same_way(tmp_path):
    """The sweep's --keep-logs run goes through the function the study's runs use, and its
    folder verifies against its manifest."""
    from cosim.results.outputs import verify
    from cosim.scenario import load
    from cosim.studies import pool, study, sweep

    assert study.run_to_folder is sweep.run_to_folder is pool.run_to_folder
    sc = load("joint_ctc_x1").with_changes(master={"duration": 0.01})
    res = sweep.sweep_task(sc.data, str(sc.path) if sc.path else None, str(tmp_path / "run"),
                           None)
    assert res["status"] == "complete", res["row"]["error"]
    assert verify(tmp_path / "run")
