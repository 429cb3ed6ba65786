"""Figures of a run (matplotlib, Agg): tracking, errors, torques against limits, mass
estimates, and the 3D flange path for operational-space runs (desired green, actual red,
as in the thesis figures 6.36 ff.)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..results.outputs import atomic_file  # noqa: E402
from ..results.result import Result  # noqa: E402
from .metrics import flange_paths, record_controller, torque_signal  # noqa: E402


def _joint_grid(n: int, title: str) -> tuple[Any, np.ndarray]:
    """A grid of one panel per joint, t [s] under the bottom panel of every column, unused
    panels hidden."""
    cols = 3 if n > 4 else n
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 2.6 * rows), sharex=True,
                             squeeze=False)
    fig.suptitle(title)
    flat = axes.ravel()
    for k, ax in enumerate(flat):
        if k >= n:
            ax.set_visible(False)
        elif k + cols >= n:  # nothing below it in its column
            ax.set_xlabel("t [s]")
            ax.xaxis.set_tick_params(labelbottom=True)
    return fig, flat[:n]


def _tau_signal(res: Result) -> str:
    name = torque_signal(res)
    if name is None:
        raise KeyError("no torque signal in the result")
    return name


def _torque_panel(ax: Any, t: np.ndarray, tau: np.ndarray, limit: float | None,
                  joint: int) -> None:
    """One joint's torque, scaled to the torque itself (scaling every panel to its limit
    flattens the wrist joints, which use a few percent of theirs). The limit and the peak's
    share of it head the panel; its lines are drawn when they lie near the torque's range."""
    ax.plot(t, tau, "k-", lw=1.0)
    lo, hi = (float(np.min(tau)), float(np.max(tau))) if tau.size else (-1.0, 1.0)
    peak = max(abs(lo), abs(hi))
    pad = 0.08 * max(hi - lo, 1e-9)
    if limit is None or not np.isfinite(limit):
        ax.set_title(f"joint {joint}: no limit", fontsize=9)
        ax.set_ylim(lo - pad, hi + pad)
        return
    share = 100 * peak / limit
    share_text = f"{share:.0f}" if share >= 10 else f"{share:.2g}"
    ax.set_title(f"joint {joint}: limit ±{limit:g} N m, peak {share_text} %",
                 fontsize=9, color="r" if peak >= 0.999 * limit else "k")
    if peak >= 0.5 * limit:  # the limit is part of this joint's story: show it to scale
        for s in (-1, 1):
            ax.axhline(s * limit, color="r", ls=":", lw=1.2)
        ax.set_ylim(min(lo, -limit) - pad, max(hi, limit) + pad)
    else:
        ax.set_ylim(lo - pad, hi + pad)


def run_figures(res: Result, ctx: dict[str, Any], out: Path, title: str) -> list[Path]:
    """Write the per-run figures into `out`; returns their paths. Angles in rad, as every
    table of the project."""
    out.mkdir(parents=True, exist_ok=True)
    t = res.time
    q = res["plant.q"]
    qd_ref = res["traj.q_d"]
    n = q.shape[1]
    paths = []

    fig, axes = _joint_grid(n, f"{title}: joint tracking")
    for j in range(n):
        axes[j].plot(t, qd_ref[:, j], "g-", lw=1.5, label="desired")
        axes[j].plot(t, q[:, j], "r--", lw=1.0, label="actual")
        axes[j].set_ylabel(f"q{j + 1} [rad]")
    axes[0].legend(fontsize=8)
    paths.append(_save(fig, out / "tracking.png"))

    fig, axes = _joint_grid(n, f"{title}: position error q_d - q")
    err = qd_ref - q
    for j in range(n):
        axes[j].plot(t, err[:, j], "b-", lw=1.0)
        axes[j].set_ylabel(f"e{j + 1} [rad]")
    paths.append(_save(fig, out / "errors.png"))

    tau = res[_tau_signal(res)]
    limits = ctx.get("torque_limits")  # the torque-limit block's, None without one
    fig, axes = _joint_grid(n, f"{title}: joint torques" + (" and limits" if limits is not None
                                                           else ""))
    for j in range(n):
        _torque_panel(axes[j], t, tau[:, j], None if limits is None else float(limits[j]), j + 1)
        axes[j].set_ylabel(f"tau{j + 1} [N m]")
    if limits is not None:
        from matplotlib.lines import Line2D

        fig.legend([Line2D([], [], color="k", lw=1.0), Line2D([], [], color="r", ls=":", lw=1.2)],
                   ["applied torque", "torque limit ±tau_max (drawn where the peak reaches "
                    "half of it; every panel's title gives it)"],
                   loc="lower center", ncol=2, frameon=False, fontsize=8)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        paths.append(_save(fig, out / "torques.png", layout=False))
    else:
        paths.append(_save(fig, out / "torques.png"))

    est = next((res[k] for k in ("actc.m_hat", "slotine.m_hat") if k in res), None)
    if est is not None:
        true = ctx["plant"].mass_parameters[: est.shape[1]]
        fig, axes = _joint_grid(est.shape[1], f"{title}: mass estimates")
        for j in range(est.shape[1]):
            axes[j].plot(t, est[:, j], "b-", lw=1.2, label="estimate")
            axes[j].axhline(true[j], color="g", ls="--", lw=1.0, label="true")
            axes[j].set_ylabel(f"m{j + 1} [kg]")
        axes[0].legend(fontsize=8)
        paths.append(_save(fig, out / "masses.png"))

    if ctx.get("study") == "operational":
        p_des, p_act = flange_paths(ctx["robot"], res)
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
        ax.plot(*p_des.T, "g-", lw=2.0, label="desired")
        ax.plot(*p_act.T, "r-", lw=1.0, label="actual")
        # Equal scales on the three axes, or a millimetre offset looks like a metre.
        both = np.vstack([p_des, p_act])
        mid = 0.5 * (both.max(axis=0) + both.min(axis=0))
        half = 0.5 * np.max(both.max(axis=0) - both.min(axis=0)) * 1.05
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"{title}: flange path")
        ax.legend()
        paths.append(_save(fig, out / "flange_path.png"))
    return paths


def settled_rms(record: dict[str, Any]) -> float:
    """The RMS error once the transient is over: `rms_error_settled_rad` where the record
    has it, else the last half's RMS (the same number under its older name)."""
    value = record.get("rms_error_settled_rad")
    return float(record["rms_error_last_half_rad"] if value is None else value)


_CONTROLLER_NAMES = {"ctc": "CTC", "actc": "ACTC (thesis Γ = 500 I)",
                     "actc-scaled": "ACTC (Γ_i = γ m_i²)"}


def summary_figure(records: list[dict[str, Any]], out: Path) -> Path:
    """RMS joint error [rad] by case and controller (log scale): a row per study, the
    whole-run RMS beside the settled RMS; one legend below the panels, clear of the bars."""
    studies = [s for s in ("joint", "operational", "excitation")
               if any(r["study"] == s for r in records)]
    fig, axes = plt.subplots(len(studies), 2, figsize=(11, 3.4 * len(studies) + 0.6),
                             squeeze=False)

    order = {"ctc": 0, "actc": 1, "actc-scaled": 2}
    ctrls = sorted({record_controller(r) for r in records}, key=lambda c: (order.get(c, 9), c))
    colours = {c: f"C{i}" for i, c in enumerate(ctrls)}
    metrics = (("whole run", lambda r: float(r["rms_error_rad"])),
               ("settled (after the transient)", settled_rms))
    for row, study in zip(axes, studies, strict=True):
        rows = [r for r in records if r["study"] == study]
        factors = sorted({r["mass_factor"] for r in rows})
        here = [c for c in ctrls if any(record_controller(r) == c for r in rows)]
        width = 0.8 / len(here)
        values = [v for r in rows for v in (float(r["rms_error_rad"]), settled_rms(r))
                  if v > 0]
        lo, hi = (min(values), max(values)) if values else (1e-6, 1.0)
        for ax, (what, value) in zip(row, metrics, strict=True):
            for i, c in enumerate(here):
                vals = [next((value(r) for r in rows if record_controller(r) == c
                              and r["mass_factor"] == f), np.nan) for f in factors]
                ax.bar(np.arange(len(factors)) + i * width, vals, width, color=colours[c],
                       label=_CONTROLLER_NAMES.get(c, c))
            ax.set_xticks(np.arange(len(factors)) + width * (len(here) - 1) / 2)
            ax.set_xticklabels([f"x{f:g}" for f in factors])
            ax.set_yscale("log")
            ax.set_ylim(lo / 2, hi * 2)  # both panels of a study on one scale
            ax.set_xlabel("controller mass factor")
            ax.set_ylabel("RMS joint error [rad]")
            ax.set_title(f"{study} study: {what}")
            ax.grid(axis="y", which="major", alpha=0.3)
    handles = {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=len(handles),
               frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _save(fig, out, layout=False)


def _save(fig: Any, path: Path, *, layout: bool = True) -> Path:
    """Write the figure atomically (a reader never sees half a PNG) and close it."""
    if layout:
        fig.tight_layout()
    try:
        with atomic_file(path) as fh:
            fig.savefig(fh, format="png", dpi=90)
    finally:
        plt.close(fig)
    return path
