"""Running a study: many scenario runs into one output folder, in parallel, with one
summary, figure and report (the thesis study is one, cosim/thesis.py)."""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from .scenario import SCENARIO_DIR, load
from .thesis import RECOMMENDED_CASES, THESIS_CASES, _report, acceptance


def _one(args: tuple[str, str, bool]) -> dict[str, Any]:
    name, out, plot = args
    from .runner import run_scenario

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sc = load(SCENARIO_DIR / f"{name}.toml")
    _, rec = run_scenario(sc, Path(out) / name, plot=plot, progress=False)
    return rec


def run_study(out: str | Path, *, jobs: int = 2, plot: bool = True,
              recommended: bool = True, cases: list[str] | None = None,
              echo: Any = print) -> dict[str, Any]:
    """Run the study into `out`; writes summary.json, summary.png and report.md."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if cases is not None and not cases:
        raise ValueError("run_study: cases is empty (None runs the thesis cases)")
    names = list(cases or THESIS_CASES)
    extra = [] if (cases or not recommended) else list(RECOMMENDED_CASES)
    t0 = time.perf_counter()
    todo = [(n, str(out), plot) for n in names + extra]
    records: list[dict[str, Any]] = []
    if jobs <= 1:
        for i, a in enumerate(todo):
            records.append(_one(a))
            echo(f"[{i + 1}/{len(todo)}] {a[0]}: rms error "
                 f"{records[-1]['rms_error_rad']:.3e} rad")
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for i, rec in enumerate(pool.map(_one, todo)):
                records.append(rec)
                echo(f"[{i + 1}/{len(todo)}] {rec['scenario']}: rms error "
                     f"{rec['rms_error_rad']:.3e} rad ({rec['wall_time_s']:.1f} s)")
    sim_wall = time.perf_counter() - t0
    thesis = [r for r in records if r["scenario"] in names]
    rec_extra = [r for r in records if r["scenario"] in extra]
    (out / "summary.json").write_text(json.dumps(thesis, indent=1))
    if rec_extra:
        (out / "summary_recommended.json").write_text(json.dumps(rec_extra, indent=1))
    figures = []
    if plot:
        from .plots import summary_figure

        figures.append(summary_figure(thesis + rec_extra, out / "summary.png").name)
    checks = acceptance(thesis)
    report = _report(thesis, rec_extra, checks, figures, sim_wall)
    (out / "report.md").write_text(report)
    from .report_html import write_report_html  # report.html beside report.md (h8, issue 15)

    write_report_html(out, thesis + rec_extra, checks, title=report.splitlines()[0].lstrip("# "),
                      animate=plot)
    total = time.perf_counter() - t0
    return {"records": thesis, "recommended": rec_extra, "checks": checks,
            "wall_time_s": total, "simulation_wall_time_s": sim_wall}
