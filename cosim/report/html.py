"""report.html of a study: the checks' verdicts first, the summary table (click a header to
sort), the summary figure, then per run its figures and its 3D animation, each loaded only
when the run is opened, so the page itself opens fast. Everything it links lies inside the
study folder (relative paths), with one shared copy of three.js; it opens offline from
the file system."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

from ..results.outputs import atomic_write_text
from .animate import LIBRARY_NAME, write_animation, write_library
from .assets import inline
from .metrics import fastest_joint, record_controller

ANIMATION = "animation.html"
COMPARE_DIR = "compare"
# The page's style and program, in static/. Sorting: numbers by value (data-num), text by
# text (data-text), empty cells last. Lazy loading: a run's images and animation get their
# src when it is opened.
STYLE_FILE = "report.css"
SCRIPT_FILE = "report.js"

# (header, record -> sort value, shown text); None sorts last.
_COLUMNS: list[tuple[str, Any, Any]] = [
    ("scenario", lambda r: r["scenario"], None),
    ("study", lambda r: r["study"], None),
    ("mass factor", lambda r: r["mass_factor"], lambda v: f"x{v:g}"),
    ("controller", record_controller, None),
    ("RMS error [rad]", lambda r: r["rms_error_rad"], lambda v: f"{v:.3e}"),
    ("settled RMS [rad]", lambda r: _settled(r), lambda v: f"{v:.3e}"),
    ("max error [rad]", lambda r: r["max_error_rad"], lambda v: f"{v:.3e}"),
    ("tip RMS [m]", lambda r: r.get("tip_rms_error_m"), lambda v: f"{v:.3e}"),
    ("saturation", lambda r: r.get("saturation_ratio"), lambda v: f"{v:.3f}"),
    ("final mass error", lambda r: r.get("final_mass_error"), lambda v: f"{v:.3f}"),
    ("max speed / limit", lambda r: _max_speed_ratio(r), lambda v: f"{v:.2f}"),
]


def _max_speed_ratio(r: dict[str, Any]) -> float | None:
    """The largest joint speed over its limit (> 1: the run left the robot's speed range)."""
    fastest = fastest_joint(r)
    return None if fastest is None else fastest[1]


# The name this module gave the record's controller before metrics.py held it (kept for the
# code and tests that import it from here).
_controller = record_controller


def _settled(r: dict[str, Any]) -> float | None:
    v = r.get("rms_error_settled_rad")
    return r.get("rms_error_last_half_rad") if v is None else v


def _needs_update(target: Path, sources: list[Path]) -> bool:
    if not target.is_file():
        return True
    mtime = target.stat().st_mtime
    return any(s.is_file() and s.stat().st_mtime > mtime for s in sources)


def _log_files(run: Path) -> list[Path]:
    return [p for p in run.iterdir() if p.name.startswith(("result.", "metadata."))]


def write_run_animations(out: Path, records: list[dict[str, Any]]
                         ) -> tuple[dict[str, str], dict[str, str]]:
    """Each run's animation.html (sharing out/three.min.js), written where it is missing or
    older than the run's log. Returns ({scenario: relative path}, {scenario: why not}): a
    run whose log cannot be animated costs its animation, not the study's report."""
    found: dict[str, str] = {}
    failed: dict[str, str] = {}
    for r in records:
        run = out / r["scenario"]
        if not (run / "metadata.json").is_file():
            failed[r["scenario"]] = "no metadata.json in its folder"
            continue
        target = run / ANIMATION
        try:
            if _needs_update(target, _log_files(run)):
                write_animation([run], target, library=f"../{LIBRARY_NAME}")
        except (ValueError, KeyError, OSError) as exc:
            failed[r["scenario"]] = f"{type(exc).__name__}: {exc}"
            continue
        found[r["scenario"]] = f"{r['scenario']}/{ANIMATION}"
    return found, failed


def write_comparisons(out: Path, records: list[dict[str, Any]]) -> dict[str, str]:
    """CTC beside ACTC (thesis Gamma) for every study and mass factor that has both, as
    compare/<study>_x<factor>.html; returns {label: relative path}."""
    pairs: dict[tuple[str, float], dict[str, dict[str, Any]]] = {}
    for r in records:
        pairs.setdefault((r["study"], r["mass_factor"]), {})[record_controller(r)] = r
    found: dict[str, str] = {}
    for (study, factor), by in sorted(pairs.items()):
        runs = [by[c]["scenario"] for c in ("ctc", "actc") if c in by]
        if len(runs) < 2 or not all((out / s / "metadata.json").is_file() for s in runs):
            continue
        (out / COMPARE_DIR).mkdir(exist_ok=True)
        name = f"{study}_x{factor:g}.html"
        target = out / COMPARE_DIR / name
        if _needs_update(target, [f for s in runs for f in _log_files(out / s)]):
            write_animation([out / s for s in runs], target, library=f"../{LIBRARY_NAME}")
        found[f"{study} x{factor:g}: CTC | ACTC"] = f"{COMPARE_DIR}/{name}"
    return found


def _table(records: list[dict[str, Any]]) -> list[str]:
    rows = ["<table id='summary'><thead><tr>"]
    rows += [f"<th data-col='{i}' tabindex='0'>{html.escape(h)}</th>"
             for i, (h, _, _) in enumerate(_COLUMNS)]
    rows.append("</tr></thead><tbody>")
    for r in records:
        cells = []
        for head, value, show in _COLUMNS:
            v = value(r)
            text = "-" if v is None else (show(v) if show else str(v))
            key = "" if v is None else (repr(float(v)) if isinstance(v, int | float)
                                        else str(v))
            kind = "num" if isinstance(v, int | float) else "text"
            if head == "scenario":
                text = f"<a href='#run-{html.escape(v)}'>{html.escape(v)}</a>"
            else:
                text = html.escape(text)
            cells.append(f"<td data-{kind}='{html.escape(key)}'>{text}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    rows.append("</tbody></table>")
    return rows


def report_html(out: Path, records: list[dict[str, Any]], checks: dict[str, bool], *,
                title: str, animations: dict[str, str], comparisons: dict[str, str],
                missing: dict[str, str] | None = None) -> str:
    """The study's `report.html` as one offline page: the checks, a sortable summary table
    of `records`, the figures in `out`, and per run its animation (`animations`: run name to
    page) and comparisons; `missing` names runs that did not finish and why."""
    ok = all(checks.values())
    missing = missing or {}
    parts = [f"<h1>{html.escape(title)}</h1>",
             f"<section id='checks' class='{'pass' if ok else 'fail'}'>",
             f"<h2>Checks: {'all pass' if ok else 'FAILED'} "
             f"({sum(checks.values())}/{len(checks)})</h2><ul>"]
    parts += [f"<li class='{'pass' if v else 'fail'}'>{'PASS' if v else 'FAIL'}: "
              f"{html.escape(k)}</li>" for k, v in checks.items()]
    parts += ["</ul></section>", "<h2>Summary</h2>",
              "<p>Click a column header to sort (again to reverse). RMS over all joints and "
              "samples; settled: after the transient.</p>"]
    parts += _table(records)
    if (out / "summary.png").is_file():
        parts.append("<p><img src='summary.png' alt='summary figure' class='summary'></p>")
    if comparisons:
        parts.append("<h2>CTC beside ACTC</h2><ul>")
        parts += [f"<li><a href='{html.escape(p)}'>{html.escape(k)}</a></li>"
                  for k, p in comparisons.items()]
        parts.append("</ul>")
    parts.append("<h2>Runs</h2><p>Open a run to load its figures and animation.</p>")
    for r in records:
        name = r["scenario"]
        parts.append(f"<details class='run' id='run-{html.escape(name)}'><summary>"
                     f"<b>{html.escape(name)}</b>: RMS error {r['rms_error_rad']:.3e} rad"
                     "</summary>")
        figs = [f for f in r.get("figures", []) if (out / name / f).is_file()]
        parts += [f"<img data-src='{html.escape(name)}/{html.escape(f)}' "
                  f"alt='{html.escape(name)} {html.escape(f)}'>" for f in figs]
        if name in animations:
            parts.append(f"<p><a href='{html.escape(animations[name])}'>animation "
                         "(full page)</a></p><iframe class='anim' "
                         f"data-src='{html.escape(animations[name])}' title='{html.escape(name)}"
                         " animation'></iframe>")
        if name in missing:
            parts.append(f"<p class='fail'>No animation: {html.escape(missing[name])}</p>")
        elif not figs and name not in animations:
            parts.append("<p>No figures or animation in this run's folder.</p>")
        parts.append("</details>")
    body = "\n".join(parts)
    return (f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{html.escape(title)}</title><style>\n{inline(STYLE_FILE)}</style>"
            f"</head><body>\n{body}\n<script>\n{inline(SCRIPT_FILE)}</script></body></html>\n")


def write_report_html(out: str | Path, records: list[dict[str, Any]],
                      checks: dict[str, bool], *, title: str = "Study report",
                      animate: bool = True, comparisons: bool = False) -> Path:
    """Write out/report.html (and, with `animate`, each run's animation.html and one shared
    three.min.js; with `comparisons`, the CTC | ACTC pages). Returns the report's path."""
    out = Path(out)
    anims: dict[str, str] = {}
    missing: dict[str, str] = {}
    pairs: dict[str, str] = {}
    if animate or comparisons:
        write_library(out)
        if animate:
            anims, missing = write_run_animations(out, records)
        if comparisons:
            pairs = write_comparisons(out, records)
    page = report_html(out, records, checks, title=title, animations=anims, comparisons=pairs,
                       missing=missing)
    path = out / "report.html"
    atomic_write_text(path, page)
    return path
