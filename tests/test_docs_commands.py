"""Every command that README.md, fmu/README.md and docs/*.md show works as written from the
root of a fresh clone (issue 9, item 10).

The test copies the repository's files (tracked and untracked, not ignored: what a clone
plus the change under test holds) to a temporary folder and runs each command there with
bash, on the installed package, checking its exit status. A command is a line of a shell
code block, or an inline code span with arguments, that starts with one of COMMAND_WORDS.

A command that is too long for the suite, or names a placeholder (DIR, FILE), has its
short variants in SHORT; a command this test cannot run has its reason in NOT_RUN. Any other
command runs exactly as written, so a new command in the docs that does not work fails
here until it works or gets a row.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import require_program

ROOT = Path(__file__).resolve().parent.parent
COMMAND_WORDS = ("soacosim", "python", "python3", "pip", "pytest", "c++")
# `soacosim run`, `python`: the name of a program or subcommand in prose, not a command
MIN_WORDS = {"soacosim": 3, "python": 2, "python3": 2, "pip": 2, "pytest": 2, "c++": 3}

# command as the docs show it -> the short variants run instead
SHORT: dict[str, list[str]] = {
    "python bench/dynamics.py": ["python bench/dynamics.py --repeat 1 --sizes 6"],
    "python bench/fmu.py": ["python bench/fmu.py --steps 200 --repeat 1 --drift-seconds 0.1"],
    "python bench/controllers.py": ["python bench/controllers.py --reps 100 --repeats 1"],
    "python bench/cosim.py": ["python bench/cosim.py --seconds 0.2 --repeats 1"],
    "python bench/cosim.py --thesis": [
        "python bench/cosim.py --thesis --seconds 0.2 --repeats 1 --thesis-cases joint_ctc_x1"],
    "soacosim analyze --out DIR": ["soacosim analyze --out results/analysis-dir --step 0"],
    "soacosim run FILE": [
        "printf '[master]\\nduration = 0.05\\n' > short.toml && soacosim run short.toml "
        "--out results/file"],
    "soacosim run SCENARIO --out DIR": [
        "printf '[controller]\\ntype = \"actc\"\\n[master]\\nduration = 0.05\\n' > s.toml "
        "&& soacosim run s.toml --out results/scenario-dir --plot"],
    # brackets mark the optional flag: both forms
    "soacosim fmu info IRB6620.fmu [--causality parameter]": [
        "soacosim fmu info IRB6620.fmu", "soacosim fmu info IRB6620.fmu --causality parameter"],
    # arm.urdf stands for the user's URDF: write one first (-I: the clone's root, where
    # the source folders lack the compiled extension, is not put on sys.path)
    "soacosim fmu build --urdf arm.urdf --out arm.fmu": [
        "python -I -c \"from plant import Robot; Robot.irb6620().to_urdf('arm.urdf')\" && "
        "soacosim fmu build --urdf arm.urdf --out arm.fmu"],
    "python bench/logsize.py --hour": ["python bench/logsize.py --seconds 2"],
    "python bench/sweep.py": ["python bench/sweep.py --runs 6 --seconds 0.2"],
    # FILE / DIR stand for the user's sweep file and folder: a two-run sweep
    "soacosim sweep FILE --out DIR": [
        "printf 'base = \\\"joint_ctc_x1\\\"\\n[set]\\n\\\"master.duration\\\" = 0.05\\n"
        "[grid]\\n\\\"controller.kp\\\" = [50.0, 100.0]\\n' > mini.toml && "
        "soacosim sweep mini.toml --out results/mini --workers 1 --quiet --no-plots"],
    # the shipped 144-run map takes minutes: the same command on its first grid values
    "soacosim sweep stability_kp_kv --out results/stability": [
        "soacosim sweep --list | grep -qx stability_kp_kv && printf 'base = "
        "\\\"joint_ctc_x1\\\"\\n[set]\\n\\\"master.duration\\\" = 0.05\\n"
        "\\\"master.delay\\\" = 1\\n[grid]\\n\\\"controller.kp\\\" = [50.0, 400.0]\\n"
        "\\\"controller.kv\\\" = [10.0, 40.0]\\n' > map.toml && soacosim sweep map.toml "
        "--out results/stability --workers 1 --quiet"],
    # FILE, X, J=V stand for the user's URDF, tip link and lock: the IRB 6620's URDF with
    # its flange on link 5 and joint 6 held
    "soacosim robot info FILE --tip X --lock J=V": [
        "python -c \"from plant import Robot; Robot.irb6620().to_urdf('arm.urdf')\" && "
        "soacosim robot info arm.urdf --tip wrist_housing --lock joint_6=0.5"],
    # the optimisation takes a minute: the same command with 2 harmonics and 3 iterations
    # (tests/test_excitation.py runs the optimiser and checks the shipped file)
    "soacosim excitation --robot irb6620 --out FILE": [
        "soacosim excitation --robot irb6620 --out results/excitation.json --harmonics 2 "
        "--samples 12 --starts 1 --maxiter 3"],
    "soacosim excitation --robot irb6620 --out cosim/trajectories/irb6620_excitation.json": [
        "soacosim excitation --robot irb6620 --out cosim/trajectories/irb6620_excitation.json "
        "--harmonics 2 --samples 12 --starts 1 --maxiter 3"],
    # without results/thesis the bench runs the whole study first (minutes): a study of
    # 0.2 s runs (its checks fail at that length: `;`), then one opening of each page
    "python bench/report_html.py": [
        "soacosim thesis --out results/thesis --jobs 2 --duration 0.2 > /dev/null; "
        "python bench/report_html.py --repeats 1"],
    "soacosim animate RUN_DIR [--out FILE.html]": [
        "printf '[master]\\nduration = 0.05\\n' > a.toml && soacosim run a.toml --out results/a "
        "--quiet && soacosim animate results/a && soacosim animate results/a --out a.html"],
    "soacosim animate A B": [
        "printf '[master]\\nduration = 0.05\\n' > b.toml && soacosim run b.toml --out results/b "
        "--quiet && soacosim run b.toml --out results/c --quiet && "
        "soacosim animate results/b results/c"],
}

# command as the docs show it -> why this test does not run it
NOT_RUN: dict[str, str] = {
    "python3 -m venv .venv && . .venv/bin/activate && pip install . && soacosim thesis --out "
    "results/thesis --jobs 2": ".ci/run runs this Quick-start block (ci:main) in a fresh venv",
    "python3 -m venv .venv && . .venv/bin/activate && pip install \".[test,docs]\" && pytest -q "
    "&& mkdocs build --strict":
        ".ci/run runs this Quick-start block (ci:test) in a fresh venv",
    "soacosim thesis --out DIR --jobs 2": "the ci:main command with DIR = results/thesis, run "
                                          "by .ci/run",
    "soacosim thesis --out DIR": "the ci:main command with DIR = results/thesis, run by .ci/run",
    "python -m pytest": "the README names it as the way not to run the tests",
    "pytest tests/test_fmu_sim.py": "part of this test suite",
    "pytest -n 0": "this test suite, in one process",
    "soacosim thesis --out results/thesis --jobs 2": "the ci:main command, run by .ci/run",
    "soacosim thesis --animate": "names the flag in prose; the study is the ci:main command",
    "soacosim thesis --inertial --out DIR": "the whole study plus 10 numpy-only runs (~10 "
                                            "min); tests/test_study_dask.py checks the flag",
    "soacosim analyze --delay": "names the flag in prose (docs/scenarios.md, [master] delay)",
    "soacosim run --format": "names the flag in prose (docs/scenarios.md, [master] formats)",
    "soacosim run --engine": "names the flag in prose (docs/engine.md, [master] engine)",
}

# command as the docs show it -> the system programs it runs (tests/conftest.py: a missing
# one skips its command, naming the Debian package, or fails it under CI)
NEEDS_PROGRAMS: dict[str, tuple[str, ...]] = {
    "python bench/report_html.py": ("chromium", "chromedriver"),
}


def doc_files(root: Path) -> list[Path]:
    return [root / "README.md", root / "fmu" / "README.md", *sorted((root / "docs").glob("*.md"))]


def commands(text: str) -> list[str]:
    """The commands of one Markdown text, in order: shell-block lines (a trailing comment
    dropped) and inline code spans that start with a command word and have arguments."""
    out: list[str] = []
    in_block, lang = False, ""
    for line in text.splitlines():
        fence = re.match(r"^\s*```\s*(\w*)", line)
        if fence:
            in_block, lang = not in_block, fence.group(1)
            continue
        if in_block:
            words = line.split()
            if lang in ("", "sh", "bash", "shell", "console") and words and \
                    words[0] in COMMAND_WORDS:
                out.append(re.sub(r"\s+#.*$", "", line.strip()))
            continue
        for span in re.findall(r"`([^`\n]+)`", line):
            words = span.split()
            if words and words[0] in COMMAND_WORDS and len(words) >= MIN_WORDS[words[0]]:
                out.append(span.strip())
    return out


def all_commands(root: Path) -> list[str]:
    seen: dict[str, None] = {}
    for doc in doc_files(root):
        for cmd in commands(doc.read_text()):
            seen.setdefault(cmd, None)
    return list(seen)


def fresh_copy(dest: Path) -> Path:
    """The repository's files (as a clone of this change holds them) under dest."""
    listing = subprocess.run(["git", "ls-files", "-z", "-co", "--exclude-standard"],
                             cwd=ROOT, capture_output=True, check=True).stdout
    for name in listing.decode().split("\0"):
        src = ROOT / name
        if name and src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def test_extraction_finds_blocks_spans_and_skips_prose():
    text = ("Run `soacosim run --list` or `soacosim thesis`; `python`.\n"
            "```sh\nsoacosim diagram x   # wiring\n# a comment\n```\n"
            "```python\npython = 1\n```\n```\npip install .\n```\n")
    assert commands(text) == ["soacosim run --list", "soacosim diagram x", "pip install ."]


def test_tables_name_only_commands_the_docs_show():
    shown = set(all_commands(ROOT))
    stale = (set(SHORT) | set(NOT_RUN) | set(NEEDS_PROGRAMS)) - shown
    assert not stale, f"rows for commands no document shows any more: {sorted(stale)}"
    assert not set(SHORT) & set(NOT_RUN)


def _failures(repo: Path, cmds: list[str]) -> list[str]:
    """Each command's variants run with bash from the copy; one line per failure."""
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.pop("PYTHONPATH", None)
    failures = []
    for cmd in cmds:
        for variant in SHORT.get(cmd, [cmd]):
            proc = subprocess.run(["bash", "-c", variant], cwd=repo, env=env,
                                  capture_output=True, text=True, timeout=300)
            if proc.returncode != 0:
                tail = (proc.stdout + proc.stderr).strip().splitlines()[-5:]
                failures.append(f"{variant!r} (documented as {cmd!r}): exit status "
                                f"{proc.returncode}\n    " + "\n    ".join(tail))
    return failures


def test_every_documented_command_works_from_a_fresh_clone(tmp_path):
    repo = fresh_copy(tmp_path / "clone")
    cmds = [c for c in all_commands(repo) if c not in NOT_RUN and c not in NEEDS_PROGRAMS]
    failures = _failures(repo, cmds)
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("cmd", sorted(NEEDS_PROGRAMS))
def test_documented_command_with_a_system_program_works(cmd, tmp_path):
    """The commands that run a system program (the browser): the same check, on their own
    so that a machine without the program skips them alone."""
    for name in NEEDS_PROGRAMS[cmd]:
        require_program(name)
    failures = _failures(fresh_copy(tmp_path / "clone"), [cmd])
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("doc", ["README.md", "fmu/README.md", "docs/results.md"])
def test_files_the_docs_link_exist(doc):
    text = (ROOT / doc).read_text()
    for target in re.findall(r"\]\(([^)#\s]+)\)", text):
        if "://" in target:
            continue
        assert ((ROOT / doc).parent / target).exists(), f"{doc} links to missing {target}"
