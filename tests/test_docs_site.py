"""The documentation site (mkdocs.yml, docs/): every public name has a docstring and an API
page, the site builds with `mkdocs build --strict` (and a broken link or a missing page fails
that build), and every tutorial's code runs.

A tutorial page runs as a reader would run it: its code blocks in order, from the root of a
fresh copy of the repository, the ```python blocks in one namespace per page (one Python
process), each line of a shell block with bash (as tests/test_docs_commands.py runs the
commands of the other pages), on the installed package.
"""

from __future__ import annotations

import importlib
import inspect
import json
import os
import pkgutil
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from test_docs_commands import commands, fresh_copy

ROOT = Path(__file__).resolve().parent.parent
TUTORIALS = sorted((ROOT / "docs" / "tutorials").glob("*.md"))

# Packages whose `__all__` is their public API, rooms whose every public module is, and
# modules whose `__all__` is the room's API (their sub-modules are private to them).
PACKAGES = ("plant", "fmu", "controllers", "cosim")
ROOMS = ("cosim.core", "cosim.results", "cosim.report", "cosim.studies")
ROOM_PACKAGES = ("cosim.scenario", "cosim.analysis")


def public_modules() -> list[str]:
    """The modules the API reference must document, by name."""
    names = [*PACKAGES, *ROOM_PACKAGES]
    for room in ROOMS:
        pkg = importlib.import_module(room)
        names += [f"{room}.{m.name}" for m in pkgutil.iter_modules(pkg.__path__)
                  if not m.name.startswith("_")]
    return names


def public_names(module: str) -> list[tuple[str, object]]:
    """A module's public functions and classes: its `__all__`, else those it defines."""
    mod = importlib.import_module(module)
    names = getattr(mod, "__all__", None)
    if names is None:
        names = [n for n, obj in vars(mod).items() if not n.startswith("_")
                 and (inspect.isfunction(obj) or inspect.isclass(obj))
                 and getattr(obj, "__module__", None) == module]
    return [(n, getattr(mod, n)) for n in names]


def own_docstring(obj: object) -> str:
    """The docstring written for obj: not one inherited from a base class, not the
    signature a dataclass gets in place of one."""
    doc = (vars(obj).get("__doc__") if inspect.isclass(obj) else obj.__doc__) or ""
    if inspect.isclass(obj) and doc.startswith(f"{obj.__name__}("):
        return ""
    return doc.strip()


def test_every_public_function_and_class_has_a_docstring():
    missing = []
    for module in public_modules():
        for name, obj in public_names(module):
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and not own_docstring(obj):
                missing.append(f"{module}.{name}")
    assert not missing, ("public names without a docstring (write one where the name is "
                         f"defined): {missing}")


def test_the_docstring_check_sees_a_missing_one():
    from dataclasses import dataclass

    @dataclass
    class Undocumented:
        x: int

    class Base:
        """Documented."""

    class Child(Base):
        pass

    def bare():
        pass

    assert not own_docstring(Undocumented) and not own_docstring(Child)
    assert not own_docstring(bare) and own_docstring(Base)


def api_blocks() -> set[str]:
    return {m for page in (ROOT / "docs" / "api").glob("*.md")
            for m in re.findall(r"^::: ([\w.]+)\s*$", page.read_text(), flags=re.M)}


def test_every_public_module_has_an_api_page():
    missing = set(public_modules()) - api_blocks()
    assert not missing, (f"modules without a `::: module` block in docs/api/*.md: "
                         f"{sorted(missing)}")


# ---------------------------------------------------------------- the site build
def mkdocs_or_skip() -> list[str]:
    """The mkdocs command, or a skip (a failure on CI, which must build the site)."""
    try:
        import mkdocs  # noqa: F401
        import mkdocstrings  # noqa: F401
    except ImportError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set but the docs extra is missing ({exc}): "
                        "pip install \".[docs]\"")
        pytest.skip(f"mkdocs not installed ({exc}); pip install \".[docs]\" builds the site")
    return [sys.executable, "-m", "mkdocs", "build", "--strict"]


@pytest.fixture(scope="module")
def gallery_cache(tmp_path_factory) -> Path:
    """One cache of the gallery's runs (docs/hooks/gallery.py) for this module's builds: the
    first build makes them, as on a machine that never built the site."""
    return tmp_path_factory.mktemp("gallery-cache")


def build(repo: Path, out: Path, cache: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "SOACOSIM_DOCS_CACHE": str(cache)}
    env.pop("PYTHONPATH", None)  # the copy's sources, as a clone would have them
    return subprocess.run([*mkdocs_or_skip(), "--site-dir", str(out)], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=600)


def test_site_builds_strict_and_opens_offline(tmp_path, gallery_cache):
    repo = fresh_copy(tmp_path / "clone")
    proc = build(repo, tmp_path / "site", gallery_cache)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    site = tmp_path / "site"
    for page in ["index.html", "tutorials/your-robot.html", "api/cosim.core.html",
                 "thesis.html", "performance.html"]:
        assert (site / page).is_file(), page
    html = "".join(p.read_text() for p in site.rglob("*.html"))
    assert "fonts.googleapis" not in html and "fonts.gstatic" not in html
    # the API pages hold the docstrings, not only headings
    assert "class='doc doc-object doc-class'" in html or 'doc doc-object doc-class' in html
    assert "Spatial Operator Algebra" in (site / "tutorials/your-robot.html").read_text()


@pytest.mark.parametrize("breakage", ["link", "page"])
def test_a_broken_link_or_a_missing_page_fails_the_build(tmp_path, breakage, gallery_cache):
    repo = fresh_copy(tmp_path / "clone")
    if breakage == "link":
        index = repo / "docs" / "index.md"
        index.write_text(index.read_text() + "\nSee [nothing](no-such-page.md).\n")
        expected = "no-such-page.md"
    else:
        (repo / "docs" / "api" / "cosim.studies.md").unlink()
        expected = "cosim.studies.md"
    proc = build(repo, tmp_path / "site", gallery_cache)
    assert proc.returncode != 0, f"the build passed with a broken {breakage}"
    assert expected in proc.stdout + proc.stderr


# ---------------------------------------------------------------- the gallery
def test_gallery_is_built_from_runs_and_cached(tmp_path, gallery_cache):
    """The build made the gallery's runs (none is checked in), cached them under the
    package version and a hash of their inputs with a manifest that verifies, and a second
    build reuses them."""
    from cosim.results.outputs import verify

    assert not list((ROOT / "docs" / "gallery").glob("*.png")), "gallery images checked in"
    repo = fresh_copy(tmp_path / "clone")
    proc = build(repo, tmp_path / "site", gallery_cache)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (folder,) = [p for p in gallery_cache.iterdir() if not p.name.startswith(".")]
    assert verify(folder) and verify(folder / "ur5") and verify(folder / "study")
    again = build(repo, tmp_path / "site2", gallery_cache)
    assert again.returncode == 0 and "reusing the runs" in again.stderr, again.stderr
    for name in ("summary.png", "tracking.png", "irb6620.html", "ur5.html",
                 "study/report.html"):
        assert (tmp_path / "site" / "gallery" / name).stat().st_size > 1000, name


def test_gallery_opens_without_errors_and_its_animations_move(tmp_path, gallery_cache,
                                                                browser):
    from browser_helpers import console_errors, open_page
    from selenium.webdriver.common.by import By

    repo = fresh_copy(tmp_path / "clone")
    proc = build(repo, tmp_path / "site", gallery_cache)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    open_page(browser, tmp_path / "site" / "gallery" / "index.html")
    for img in browser.find_elements(By.CSS_SELECTOR, "article img"):
        wait_for(browser, "return arguments[0].complete", img)
        assert browser.execute_script("return arguments[0].naturalWidth", img) > 0
    frames = browser.find_elements(By.CSS_SELECTOR, "iframe.gallery-animation")
    assert [f.get_attribute("src").rsplit("/", 1)[-1] for f in frames] == [
        "irb6620.html", "ur5.html"]
    for frame in frames:
        # centred: below the site's sticky header, which would take the click
        browser.execute_script("arguments[0].scrollIntoView(); window.scrollBy(0, -100)", frame)
        before, src = frame.screenshot_as_png, frame.get_attribute("src")
        browser.switch_to.frame(frame)
        wait_for(browser, "return !!(window.soacosim && window.soacosim.times)")
        if src.endswith("ur5.html"):
            assert browser.execute_script("return window.soacosim.meshes") > 0
        t0 = browser.execute_script("return window.soacosim.time()")
        browser.find_element(By.ID, "play").click()
        wait_for(browser, f"return window.soacosim.time() > {t0} + 0.2")  # time runs on
        browser.find_element(By.ID, "play").click()
        browser.switch_to.default_content()
        assert frame.screenshot_as_png != before, "the arm did not move on the page"
    # Material's offline plugin points its search-worker shim at unpkg.com on every page of
    # the site (not the gallery's): offline, that one request fails; any other error counts.
    errors = [e for e in console_errors(browser) if "unpkg.com/iframe-worker" not in e]
    assert errors == []


def wait_for(driver, script: str, *args, timeout: float = 20.0) -> None:
    import time

    end = time.monotonic() + timeout
    while not driver.execute_script(script, *args):
        assert time.monotonic() < end, f"timed out waiting for: {script}"
        time.sleep(0.1)


# ---------------------------------------------------------------- tutorials
def blocks(text: str) -> list[tuple[str, str]]:
    """The fenced code blocks of a Markdown page, in order: (language, code)."""
    return [(m.group(1), textwrap.dedent(m.group(2)))
            for m in re.finditer(r"^[ \t]*```(\w*)[^\n]*\n(.*?)^[ \t]*```[ \t]*$", text,
                                 flags=re.M | re.S)]


RUNNER = '''
import json, subprocess, sys, traceback
steps = json.load(open(sys.argv[1]))
namespace = {"__name__": "__tutorial__"}
for i, (lang, code) in enumerate(steps):
    if lang == "python":
        try:
            exec(compile(code, f"block {i + 1}", "exec"), namespace)
        except BaseException:
            print(f"block {i + 1} (python) failed:\\n{code}\\n{traceback.format_exc()}")
            sys.exit(1)
    else:
        proc = subprocess.run(["bash", "-c", code], capture_output=True, text=True)
        print(proc.stdout, end="")
        if proc.returncode != 0:
            print(f"block {i + 1} (sh) failed: {code!r}, exit status {proc.returncode}\\n"
                  + proc.stderr)
            sys.exit(1)
'''


def tutorial_steps(text: str) -> list[tuple[str, str]]:
    """A page's python blocks and its shell commands (one step a command), in order."""
    steps: list[tuple[str, str]] = []
    for lang, code in blocks(text):
        if lang == "python":
            steps.append(("python", code))
        elif lang in ("sh", "bash", "shell", "console"):
            steps += [("sh", c) for c in commands(f"```sh\n{code}```\n")]
    return steps


def test_tutorial_extraction_keeps_the_order():
    text = ("# T\n```python\nx = 1\n```\n\n```sh\nsoacosim run --list  # all\n"
            "echo no\n```\n```python\nassert x == 1\n```\n```toml\na = 1\n```\n")
    assert tutorial_steps(text) == [("python", "x = 1\n"), ("sh", "soacosim run --list"),
                                    ("python", "assert x == 1\n")]


def test_there_are_tutorials():
    names = {p.stem for p in TUTORIALS}
    assert {"your-robot", "your-controller"} <= names, names


@pytest.mark.parametrize("page", TUTORIALS, ids=lambda p: p.stem)
def test_every_code_block_of_a_tutorial_runs(tmp_path, page):
    repo = fresh_copy(tmp_path / "clone")
    steps = tutorial_steps(page.read_text())
    assert steps, f"{page.name} has no code blocks"
    (tmp_path / "steps.json").write_text(json.dumps(steps))
    (tmp_path / "runner.py").write_text(RUNNER)
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, str(tmp_path / "runner.py"),
                           str(tmp_path / "steps.json")], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"{page.name}: {proc.stdout[-4000:]}{proc.stderr[-2000:]}"


def test_every_tutorial_is_in_the_site_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in TUTORIALS:
        assert f"tutorials/{page.name}" in nav, f"{page.name} is not in mkdocs.yml's nav"


def test_site_folder_is_ignored():
    assert "site/" in (ROOT / ".gitignore").read_text().split()
    assert shutil.which("git") is None or subprocess.run(
        ["git", "check-ignore", "-q", "site/index.html"], cwd=ROOT).returncode == 0
