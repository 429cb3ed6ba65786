"""Run one scenario: build its diagram, simulate, save results, compute metrics, plot."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from .master import Master, SimulationError
from .result import Result, versions
from .scenario import Scenario, build_diagram


def flange_paths(robot: Any, res: Result) -> tuple[np.ndarray, np.ndarray]:
    """Desired and actual flange positions from the logged joint signals (the same
    kinematics as the FMU's p_tip output)."""
    p_des = np.array([robot.tip_pose(q)[:3, 3] for q in res["traj.q_d"]])
    p_act = np.array([robot.tip_pose(q)[:3, 3] for q in res["plant.q"]])
    return p_des, p_act


def metrics(sc: Scenario, res: Result, ctx: dict[str, Any]) -> dict[str, Any]:
    """The summary record of a run (fields of summary.json, see docs/results.md)."""
    err = res["traj.q_d"] - res["plant.q"]
    rec: dict[str, Any] = {
        "scenario": sc.name,
        "study": sc.data["study"],
        "mass_factor": sc["controller"]["mass_factor"],
        "controller": sc["controller"]["type"],
        "gamma_mode": sc["controller"]["gamma_mode"] if sc["controller"]["type"] in (
            "actc", "slotine") else None,
        # RMS over all joints and samples; max over both.
        "rms_error_rad": float(np.sqrt(np.mean(err**2))),
        "max_error_rad": float(np.max(np.abs(err))),
        "rms_error_last_half_rad": float(np.sqrt(np.mean(err[err.shape[0] // 2:] ** 2))),
        "tip_rms_error_m": None,
        # Share of samples in which at least one joint sits on its torque limit.
        "saturation_ratio": float(np.mean(np.any(res["limit.saturated"] > 0.5, axis=1)))
        if "limit.saturated" in res else 0.0,
    }
    if sc.data["study"] == "operational":
        p_des, p_act = flange_paths(ctx["robot"], res)
        rec["tip_rms_error_m"] = float(np.sqrt(np.mean(np.sum((p_des - p_act) ** 2, axis=1))))
    true = ctx["plant"].masses
    est_key = next((k for k in ("actc.m_hat", "slotine.m_hat") if k in res), None)
    final = res[est_key][-1, : true.size] if est_key else ctx["model"].masses
    # Relative error of the controller's link masses at the end of the run.
    rec["final_mass_error"] = float(np.linalg.norm(final - true) / np.linalg.norm(true))
    rec["final_masses"] = final.tolist()
    return rec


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
