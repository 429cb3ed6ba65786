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
from .thesis import PAYLOAD_CASES, RECOMMENDED_CASES, THESIS_CASES, _report, acceptance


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
    extra = [] if (cases or not recommended) else list(RECOMMENDED_CASES + PAYLOAD_CASES)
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
    # One summary of every controller (field `controller`), thesis cases first.
    (out / "summary.json").write_text(json.dumps(records, indent=1))
    figures = []
    if plot:
        from .plots import summary_figure

        figures.append(summary_figure(records, out / "summary.png").name)
    checks = acceptance(records)
    report = _report(records, [], checks, figures, sim_wall)
    (out / "report.md").write_text(report)
    total = time.perf_counter() - t0
    return {"records": records, "checks": checks,
            "wall_time_s": total, "simulation_wall_time_s": sim_wall}
