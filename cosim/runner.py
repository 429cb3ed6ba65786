"""Run one scenario: build its diagram, simulate, save results, compute metrics, plot."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .master import Master, SimulationError
from .metrics import metrics
from .result import Result, versions
from .scenario import Scenario, build_diagram


def run_scenario(sc: Scenario, out: str | Path | None = None, *, plot: bool = False,
                 progress: bool | None = None) -> tuple[Result, dict[str, Any]]:
    """Simulate a scenario. With `out`, write result.csv/.mat, metadata.json, summary.json
    of this run and (with `plot`) its figures. A failed run still writes its partial log
    before SimulationError propagates."""
    diagram, ctx = build_diagram(sc)
    ctx["study"] = sc.data["study"]
    m = sc["master"]
    t0 = time.perf_counter()
    master = Master(diagram, m["step"], log_every=m["log_every"], log=ctx["log"],
                    progress=progress)
    meta = {"scenario": sc.data, "scenario_file": str(sc.path) if sc.path else None,
            "diagram": str(diagram), "fmu": ctx["fmu"], "versions": versions()}
    try:
        res = master.run(m["duration"])
    except SimulationError as exc:
        exc.result.metadata = meta
        if out is not None:
            exc.result.save(out)
        raise
    finally:
        diagram.blocks["plant"].close()
    wall = time.perf_counter() - t0
    meta["wall_time_s"] = wall
    res.metadata = meta
    rec = metrics(sc, res, ctx)
    rec["wall_time_s"] = wall
    if out is not None:
        out = Path(out)
        res.save(out)
        if plot:
            from .plots import run_figures

            rec["figures"] = [str(p.relative_to(out)) for p in
                              run_figures(res, ctx, out, sc.name)]
        import json

        (out / "summary.json").write_text(json.dumps(rec, indent=1))
    return res, rec
