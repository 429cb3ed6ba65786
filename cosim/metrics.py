"""The summary record of a run: what a user judges a run by (docs/results.md).

Besides the whole-run error, the record carries the *settled* error (by default over the
last half of the run): the whole-run RMS of an adaptive controller is dominated by its
first seconds of adaptation, the settled figure is what it converges to (issue 12). It
also carries the per-link estimate ratios and a divergence flag (see `divergence`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .result import Result
from .scenario import Scenario

# Estimate blocks whose `m_hat` output the metrics read, in the diagram's names.
ESTIMATE_SIGNALS = ("actc.m_hat", "slotine.m_hat")

# Divergence test (docs/references.md §3, "stability of the sampled update"): a run has
# diverged when an estimate sits on a bound of its projection for at least this share of
# the settled window, or when the tracking error's Lyapunov term grows over the run's
# last windows (V of the last window this many times the window before it, and above the
# floor below, so that numerical noise about an exact model never counts).
PINNED_SHARE = 0.05
V_GROWTH = 4.0
V_FLOOR_RAD = 1e-4


def flange_paths(robot: Any, res: Result) -> tuple[np.ndarray, np.ndarray]:
    """Desired and actual flange positions from the logged joint signals (the same
    kinematics as the FMU's p_tip output)."""
    p_des = np.array([robot.tip_pose(q)[:3, 3] for q in res["traj.q_d"]])
    p_act = np.array([robot.tip_pose(q)[:3, 3] for q in res["plant.q"]])
    return p_des, p_act


def controller_label(controller: dict[str, Any]) -> str:
    """The record's `controller`: "ctc", "actc" (the thesis's Gamma = 500 I),
    "actc-recommended" (the default adaptive setting, composite least squares),
    "actc-scaled" (the per-link gradient gain Gamma_i = gamma m_i^2), "slotine-li", "pd"."""
    kind = controller["type"]
    if kind == "actc":
        if controller["adaptation"] == "composite":
            return "actc-recommended"
        return {"thesis": "actc", "scaled": "actc-scaled"}[controller["gamma_mode"]]
    return {"slotine": "slotine-li"}.get(kind, kind)


def divergence(times: np.ndarray, err: np.ndarray, est: np.ndarray | None,
               lo: np.ndarray | None, hi: np.ndarray | None, settled_from: float
               ) -> dict[str, Any]:
    """Whether a run diverged, and why: estimates pinned at their projection bounds over
    the settled window, or the tracking error growing window over window at the end.

    V here is the mean squared joint error over a window of a tenth of the run (the
    psi^T P psi of eq. 5.10 up to its constant weights); a converging or periodic run
    keeps it flat or falling."""
    why: list[str] = []
    settled = times >= settled_from
    if est is not None and lo is not None and hi is not None and np.any(settled):
        e = est[settled]
        tol_lo, tol_hi = 1e-9 * np.abs(lo), 1e-9 * np.abs(hi)
        pinned = (e <= lo + tol_lo) | (e >= hi - tol_hi)
        share = pinned.mean(axis=0)
        links = np.flatnonzero(share >= PINNED_SHARE)
        if links.size:
            why.append("estimates pinned at a bound: " + ", ".join(
                f"parameter {k} ({share[k]:.0%} of the settled window)" for k in links))
    win = max(1, times.size // 10)
    if times.size >= 3 * win:
        v_last = float(np.mean(err[-win:] ** 2))
        v_prev = float(np.mean(err[-2 * win:-win] ** 2))
        v_prev2 = float(np.mean(err[-3 * win:-2 * win] ** 2))
        if (v_last > V_FLOOR_RAD**2 and v_last > V_GROWTH * v_prev
                and v_prev > v_prev2):
            why.append(f"tracking error growing: mean square {v_prev:.3g} -> {v_last:.3g} "
                       f"rad^2 over the last two windows")
    return {"diverged": bool(why), "divergence_reason": "; ".join(why) or None}


def metrics(sc: Scenario, res: Result, ctx: dict[str, Any], *,
            settled_from: float | None = None) -> dict[str, Any]:
    """The summary record of a run (fields of summary.json, see docs/results.md).

    `settled_from` [s] starts the settled window (default: half the logged duration)."""
    err = res["traj.q_d"] - res["plant.q"]
    times = np.asarray(res.time, dtype=float)
    t_start, t_end = float(times[0]), float(times[-1])
    if settled_from is None:
        settled_from = t_start + 0.5 * (t_end - t_start)
    if not t_start <= settled_from < t_end:
        raise ValueError(f"metrics: settled_from = {settled_from} s must lie in the run "
                         f"[{t_start}, {t_end}) s")
    settled = times >= settled_from
    ctrl = sc["controller"]
    rec: dict[str, Any] = {
        "scenario": sc.name,
        "study": sc.data["study"],
        "mass_factor": ctrl["mass_factor"],
        "controller": controller_label(ctrl),
        "gamma_mode": ctrl["gamma_mode"] if ctrl["type"] in ("actc", "slotine") else None,
        # RMS over all joints and samples; max over both.
        "rms_error_rad": float(np.sqrt(np.mean(err**2))),
        "max_error_rad": float(np.max(np.abs(err))),
        "rms_error_last_half_rad": float(np.sqrt(np.mean(err[err.shape[0] // 2:] ** 2))),
        "rms_error_settled_rad": float(np.sqrt(np.mean(err[settled] ** 2))),
        "settled_from_s": float(settled_from),
        # Over the whole run, one value per joint.
        "rms_error_per_joint_rad": np.sqrt(np.mean(err**2, axis=0)).tolist(),
        "tip_rms_error_m": None,
        # Share of samples in which at least one joint sits on its torque limit.
        "saturation_ratio": float(np.mean(np.any(res["limit.saturated"] > 0.5, axis=1)))
        if "limit.saturated" in res else 0.0,
    }
    if sc.data["study"] == "operational":
        p_des, p_act = flange_paths(ctx["robot"], res)
        rec["tip_rms_error_m"] = float(np.sqrt(np.mean(np.sum((p_des - p_act) ** 2, axis=1))))
    true = ctx["plant"].mass_parameters
    est_key = next((k for k in ESTIMATE_SIGNALS if k in res), None)
    est = res[est_key] if est_key else None
    n_links = ctx["plant"].dof
    final = est[-1, :n_links] if est is not None else ctx["model"].masses
    true_links = true[:n_links]
    # Relative error of the controller's link masses at the end of the run (mass-weighted).
    rec["final_mass_error"] = float(np.linalg.norm(final - true_links)
                                    / np.linalg.norm(true_links))
    rec["final_masses"] = final.tolist()
    # Per link: estimate / true at the end (1 = converged), links then payload if adapted.
    last = est[-1] if est is not None else ctx["model"].mass_parameters[:n_links]
    rec["estimate_ratio"] = (last / true[: last.size]).tolist()
    bounds = ctx.get("estimate_bounds")
    lo, hi = (bounds if bounds is not None else (None, None))
    rec.update(divergence(times, err, est, lo, hi, settled_from))
    return rec
