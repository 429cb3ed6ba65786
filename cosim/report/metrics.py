"""The summary record of a run: what a user judges a run by (docs/results.md).

Besides the whole-run error, the record carries the *settled* error (by default over the
last half of the run): the whole-run RMS of an adaptive controller is dominated by its
first seconds of adaptation, the settled figure is what it converges to. It
also carries the per-link estimate ratios and a divergence flag (see `divergence`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ..results.result import Result

if TYPE_CHECKING:  # a type only: the figures and the animation import this module
    from ..scenario import Scenario

# Estimate blocks whose `m_hat` output the metrics read, in the diagram's names.
ESTIMATE_SIGNALS = ("actc.m_hat", "slotine.m_hat")
# The joint torque the plant received, in the diagram's names: the plant's own record where
# the log has it, else the output of the last block before the plant.
TORQUE_SIGNALS = ("plant.tau_applied", "limit.tau", "inner.tau", "actc.tau", "slotine.tau",
                  "pd.tau")

# Divergence test (docs/references.md §3, "stability of the sampled update"): a run has
# diverged when an estimate sits on a bound of its projection for at least PINNED_SHARE of
# the settled window, or when the tracking error's Lyapunov term rises: over windows of
# V_WINDOW_S (no shorter than the trajectories' periods, 4-5 s, so that V of a periodic
# error is flat), the mean square error of a window exceeds V_GROWTH times the smallest of
# the windows before it (the first, the start-up transient, left out) and the floor
# below, so that numerical noise about an exact model never counts. An unstable sampled
# update shows as bursts of growing error where the frozen loop is unstable; a converging
# or periodic run keeps V falling or flat (measured ratios <= 3.3 just below the bound).
PINNED_SHARE = 0.05
V_WINDOW_S = 5.0
V_GROWTH = 4.0
V_FLOOR_RAD = 2e-4
# ... or when the settled error oscillates fast: its equivalent frequency
# sqrt(rms(second difference) / rms) / (2 pi dt) above this, while the trajectories move at
# 0.2-0.25 Hz (measured: 0.3-1.1 Hz for every stable run, 3.6-4.2 Hz once the gain is
# above the sampled-update bound).
OSCILLATION_HZ = 2.0


def flange_paths(robot: Any, res: Result) -> tuple[np.ndarray, np.ndarray]:
    """Desired and actual flange positions from the logged joint signals (the same
    kinematics as the FMU's p_tip output)."""
    return robot.tip_positions(res["traj.q_d"]), robot.tip_positions(res["plant.q"])


def torque_signal(res: Result) -> str | None:
    """The logged signal of the torque the plant received (see TORQUE_SIGNALS); None when
    the log has none."""
    return next((name for name in TORQUE_SIGNALS if name in res), None)


def record_controller(record: dict[str, Any]) -> str:
    """The controller a summary record is shown under. Records name the scaled gradient law
    "actc-scaled" themselves; older records said "actc" with gamma_mode "scaled"
    (Slotine-Li's scaled gain is no other label)."""
    scaled = record["controller"] == "actc" and record.get("gamma_mode") == "scaled"
    return "actc-scaled" if scaled else record["controller"]


def controller_label(controller: dict[str, Any]) -> str:
    """The record's `controller`: "ctc", "actc" (the thesis's Gamma = 500 I),
    "actc-recommended" (the default adaptive setting, composite least squares),
    "actc-scaled" (the per-link gradient gain Gamma_i = gamma m_i^2), "slotine-li", "pd";
    with estimate = "inertial" (ten parameters per link): "actc-inertial" (composite),
    "actc-thesis-inertial", "actc-scaled-inertial", "slotine-li-inertial"."""
    kind = controller["type"]
    if kind == "actc":
        if controller["estimate"] == "payload":
            return "payload-adaptive"
        if controller["estimate"] == "inertial":
            if controller["adaptation"] == "composite":
                return "actc-inertial"
            return f"actc-{controller['gamma_mode']}-inertial"
        if controller["adaptation"] == "composite":
            return "actc-recommended"
        return {"thesis": "actc", "scaled": "actc-scaled"}[controller["gamma_mode"]]
    if kind == "slotine" and controller["estimate"] == "inertial":
        return "slotine-li-inertial"
    return {"slotine": "slotine-li"}.get(kind, kind)


def divergence(times: np.ndarray, err: np.ndarray, est: np.ndarray | None,
               lo: np.ndarray | None, hi: np.ndarray | None, settled_from: float
               ) -> dict[str, Any]:
    """Whether a run diverged, and why: estimates pinned at their projection bounds over
    the settled window, the tracking error's V (the mean square joint error of a window,
    psi^T P psi of eq. 5.10 up to its constant weights) rising window over window (runs of
    at least 3 windows), or the settled error oscillating fast."""
    why: list[str] = []
    settled = times >= settled_from
    if est is not None and lo is not None and hi is not None and np.any(settled):
        e = est[settled][:, : lo.size]
        pinned = (e <= lo * (1 + 1e-9)) | (e >= hi * (1 - 1e-9))
        share = pinned.mean(axis=0)
        links = np.flatnonzero(share >= PINNED_SHARE)
        if links.size:
            why.append("estimates pinned at a bound: " + ", ".join(
                f"parameter {k} ({share[k]:.0%} of the settled window)" for k in links))
    e_set = err[settled]
    rms = float(np.sqrt(np.mean(e_set**2))) if e_set.size else 0.0
    if e_set.shape[0] >= 3 and rms > V_FLOOR_RAD:
        dt = float(times[1] - times[0])
        d2 = float(np.sqrt(np.mean(np.diff(e_set, 2, axis=0) ** 2)))
        f_eq = math.sqrt(d2 / rms) / (2.0 * math.pi * dt)
        if f_eq > OSCILLATION_HZ:
            why.append(f"settled error oscillating at about {f_eq:.1f} Hz")
    windows = int((times[-1] - times[0]) // V_WINDOW_S) if times.size > 1 else 0
    if windows >= 3:
        V = np.array([np.mean(w**2) for w in np.array_split(err, windows)])
        for k in range(2, windows):
            before = float(np.min(V[1:k]))
            if V[k] > V_FLOOR_RAD**2 and V[k] > V_GROWTH * before:
                why.append(f"tracking error rising: mean square {V[k]:.3g} rad^2 in window "
                           f"{k + 1}/{windows}, {V[k] / before:.1f}x the smallest before")
                break
    return {"diverged": bool(why), "divergence_reason": "; ".join(why) or None}


INERTIAL_SIGNALS = ("actc.inertial_hat", "slotine.inertial_hat")


def inertial_metrics(pi_hat: np.ndarray) -> dict[str, Any]:
    """estimate = "inertial": the smallest eigenvalue of any link's pseudo-inertia over every
    logged step, and whether all were physically consistent (> 0)."""
    from controllers.inertial import min_eigenvalues

    least = float(np.min(min_eigenvalues(np.asarray(pi_hat).reshape(-1))))
    return {"inertial_min_eigenvalue": least, "inertial_consistent": least > 0.0}


def payload_metrics(ctx: dict[str, Any], pi_hat: np.ndarray) -> dict[str, Any]:
    """The payload estimate at the end (mass, CoM in flange axes) against the plant's, and
    whether every logged estimate was physically consistent (pseudo-inertia > 0)."""
    from controllers import pseudo_inertia

    pay = ctx["plant"].payload
    R_tip, p_tip = ctx["model"].tip_frame
    last = pi_hat[-1]
    mass = float(last[0])
    com = R_tip.T @ (last[1:4] / mass - p_tip) if mass > 0 else np.full(3, np.nan)
    least = min(float(np.linalg.eigvalsh(pseudo_inertia(p))[0]) for p in pi_hat)
    return {
        "payload_mass_estimate": mass,
        "payload_com_estimate_m": com.tolist(),
        "payload_mass_error": abs(mass - pay.mass) / pay.mass if pay.mass > 0 else None,
        "payload_com_error_m": float(np.linalg.norm(com - pay.com)),
        "payload_consistent": least > 0.0,
    }


def joint_limit_metrics(robot: Any, res: Result) -> dict[str, Any]:
    """How close the plant came to its datasheet's joint limits (nothing lost, nothing
    silent: a run that leaves the robot's speed or range is flagged, not averaged in).

    `speed_ratio_per_joint`: max over the run of |q̇_i| / q̇_max,i (None for a joint without a
    speed limit); `position_excess_rad`: how far q_i went outside [lower, upper] (0 inside)."""
    limits = robot.joint_limits
    qd = np.abs(np.asarray(res["plant.qd"], dtype=float))
    q = np.asarray(res["plant.q"], dtype=float)
    vmax = np.asarray(limits.velocity, dtype=float)
    finite = np.isfinite(vmax) & (vmax > 0)
    ratio = np.full(vmax.shape, np.nan)
    ratio[finite] = np.nanmax(qd[:, finite], axis=0) / vmax[finite]
    lower, upper = np.asarray(limits.position, dtype=float).T
    excess = np.maximum(np.nanmax(q - upper, axis=0), np.nanmax(lower - q, axis=0)).clip(min=0.0)
    return {
        "speed_ratio_per_joint": [None if np.isnan(r) else float(r) for r in ratio],
        "speed_limit_exceeded": bool(np.any(ratio[finite] > 1.0)),
        "position_excess_rad": [float(x) for x in excess],
        "position_limit_exceeded": bool(np.any(excess > 0.0)),
    }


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
    if "actc.pi_hat" in res:
        rec.update(payload_metrics(ctx, res["actc.pi_hat"]))
    inertial = next((res[k] for k in INERTIAL_SIGNALS if k in res), None)
    if inertial is not None:
        rec.update(inertial_metrics(inertial))
    # How far the gradient gain could grow before the sampled update turns unstable
    # (< 1: above the bound; None: no gradient term), from the scenario's guard.
    margin = ctx.get("gain_margin")
    rec["stable_gain_margin"] = None if margin is None else float(margin)
    rec.update(divergence(times, err, est, lo, hi, settled_from))
    if "plant.qd" in res:
        rec.update(joint_limit_metrics(ctx["robot"], res))
    return rec


def fastest_joint(r: dict[str, Any]) -> tuple[int, float] | None:
    """(joint, 1-based; its largest speed over its datasheet limit) of a run record, the
    joint nearest its speed limit; None for older records and robots without limits."""
    ratios = {j: v for j, v in enumerate(r.get("speed_ratio_per_joint") or [], start=1)
              if v is not None}
    if not ratios:
        return None
    joint = max(ratios, key=ratios.__getitem__)
    return joint, ratios[joint]
