"""The summary record of a run: what a user judges a run by (docs/results.md)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .result import Result
from .scenario import Scenario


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
