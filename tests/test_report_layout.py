"""The report package's pages keep their JavaScript and CSS in files (cosim/report/static/),
not in Python strings: the pages inline those files verbatim, a file that would end its
element early is refused, and the files are package data the wheel ships."""

from __future__ import annotations

import ast
import re
import sys
from importlib import resources
from pathlib import Path

import pytest

from cosim.report import animate, assets
from cosim.report import html as report_page

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parent.parent
REPORT = ROOT / "cosim" / "report"
STATIC = REPORT / "static"
FILES = ("animation.js", "animation.css", "report.js", "report.css")

RUN = {"name": "r", "times": [0.0], "tip": [[0.0, 0.0, 0.0]]}  # enough for the template
RECORD = {"scenario": "joint_ctc_x1", "study": "joint", "mass_factor": 1.0,
          "controller": "ctc", "rms_error_rad": 1e-3, "max_error_rad": 2e-3}


def test_the_static_files_are_package_data():
    for name in FILES:
        packaged = resources.files("cosim.report").joinpath("static").joinpath(name)
        assert packaged.is_file(), name
        assert assets.static_text(name) == (STATIC / name).read_text(encoding="utf-8")
        assert assets.static_text(name).strip()


def test_the_animation_page_inlines_its_program_and_style():
    page = animate.animation_html([RUN], library="three.min.js")
    assert f"<script>\n{(STATIC / 'animation.js').read_text()}</script>" in page
    assert f"<style>\n{(STATIC / 'animation.css').read_text()}</style>" in page


def test_the_report_page_inlines_its_program_and_style(tmp_path):
    page = report_page.report_html(tmp_path, [RECORD], {"a check": True}, title="t",
                                   animations={}, comparisons={})
    assert f"<script>\n{(STATIC / 'report.js').read_text()}</script>" in page
    assert f"<style>\n{(STATIC / 'report.css').read_text()}</style>" in page


def test_no_page_program_or_style_is_left_in_a_python_string():
    for path in sorted(REPORT.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                text = node.value
                assert '"use strict"' not in text, path.name
                assert not re.search(r"^\s*[#.\w][\w.#\[\]=-]*\{[a-z-]+:", text, re.M), \
                    f"{path.name}: a CSS rule in a string"


@pytest.mark.parametrize(("name", "text"), [
    ("x.js", 'const s = "</SCRIPT>";'),
    ("x.js", "// <!-- <script>"),
    ("x.css", "p{content:'</style>'}"),
])
def test_a_file_that_would_end_its_element_is_refused(monkeypatch, name, text):
    monkeypatch.setattr(assets, "static_text", lambda _name: text)
    with pytest.raises(ValueError, match="end the element early"):
        assets.inline(name)


def test_only_scripts_and_styles_are_inlined():
    with pytest.raises(ValueError, match="only .js, .css"):
        assets.inline("animation.html")


def _gitwildmatch(pattern: str, path: str) -> bool:
    """Whether a git-style pattern (as pyproject's wheel.exclude and .gitignore use them)
    matches a path relative to the project root; directory patterns match what is below."""
    pattern = pattern.rstrip("/")
    anchored = "/" in pattern
    rx = ""
    i = 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            rx, i = rx + "(?:.*/)?", i + 3
        elif pattern.startswith("/**", i):
            rx, i = rx + "/.*", i + 3
        elif pattern[i] == "*":
            rx, i = rx + "[^/]*", i + 1
        elif pattern[i] == "?":
            rx, i = rx + "[^/]", i + 1
        else:
            rx, i = rx + re.escape(pattern[i]), i + 1
    rx = rx.lstrip("/") if anchored else rf"(?:.*/)?{rx}"
    return re.fullmatch(rf"{rx}(?:/.*)?", path) is not None


def test_the_wheel_ships_the_static_files():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["scikit-build"]
    packages = config.get("wheel", {}).get("packages", [])
    excludes = config.get("wheel", {}).get("exclude", [])
    ignored = [line.strip() for line in (ROOT / ".gitignore").read_text().splitlines()
               if line.strip() and not line.startswith("#")]
    assert "cosim" in packages
    assert _gitwildmatch("**/*.cpp", "fmu/cpp/model.cpp")  # the matcher can say yes
    assert _gitwildmatch("build/", "build/x/y.js") and not _gitwildmatch("*.so", "a.js")
    for name in FILES:
        rel = f"cosim/report/static/{name}"
        dropped = [p for p in excludes + ignored if not p.startswith("!")
                   and _gitwildmatch(p, rel)]
        assert dropped == [], f"{rel} left out of the wheel by {dropped}"
