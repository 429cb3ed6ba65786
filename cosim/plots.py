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

from .result import Result  # noqa: E402


def _joint_grid(n: int, title: str) -> tuple[Any, np.ndarray]:
    cols = 3 if n > 4 else n
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 2.6 * rows), sharex=True,
                             squeeze=False)
    fig.suptitle(title)
    return fig, axes.ravel()


def _tau_signal(res: Result) -> str:
    for name in ("plant.tau_applied", "limit.tau", "inner.tau", "actc.tau", "slotine.tau",
                 "pd.tau"):
        if name in res:
            return name
    raise KeyError("no torque signal in the result")


def run_figures(res: Result, ctx: dict[str, Any], out: Path, title: str) -> list[Path]:
    """Write the per-run figures into `out`; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    t = res.time
    q = res["plant.q"]
    qd_ref = res["traj.q_d"]
    n = q.shape[1]
    deg = 180.0 / np.pi
    paths = []

    fig, axes = _joint_grid(n, f"{title}: joint tracking")
    for j in range(n):
        axes[j].plot(t, qd_ref[:, j] * deg, "g-", lw=1.5, label="desired")
        axes[j].plot(t, q[:, j] * deg, "r--", lw=1.0, label="actual")
        axes[j].set_ylabel(f"q{j + 1} [deg]")
    axes[0].legend(fontsize=8)
    for ax in axes[-3:]:
        ax.set_xlabel("t [s]")
    paths.append(_save(fig, out / "tracking.png"))

    fig, axes = _joint_grid(n, f"{title}: position error q_d - q")
    err = (qd_ref - q) * deg
    for j in range(n):
        axes[j].plot(t, err[:, j], "b-", lw=1.0)
        axes[j].set_ylabel(f"e{j + 1} [deg]")
    for ax in axes[-3:]:
        ax.set_xlabel("t [s]")
    paths.append(_save(fig, out / "errors.png"))

    tau = res[_tau_signal(res)]
    limits = ctx.get("torque_limits")  # the torque-limit block's, None without one
    fig, axes = _joint_grid(n, f"{title}: joint torques" + (" and limits" if limits is not None
                                                           else ""))
    for j in range(n):
        axes[j].plot(t, tau[:, j], "k-", lw=1.0)
        if limits is not None and np.isfinite(limits[j]):
            for s in (-1, 1):
                axes[j].axhline(s * limits[j], color="r", ls=":", lw=1.0)
        axes[j].set_ylabel(f"tau{j + 1} [N m]")
    for ax in axes[-3:]:
        ax.set_xlabel("t [s]")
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
        from .metrics import flange_paths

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


def summary_figure(records: list[dict[str, Any]], out: Path) -> Path:
    """RMS joint error by case and controller (log scale), one panel per study."""
    studies = [s for s in ("joint", "operational") if any(r["study"] == s for r in records)]
    fig, axes = plt.subplots(1, len(studies), figsize=(6 * len(studies), 4), squeeze=False)
    for ax, study in zip(axes[0], studies, strict=True):
        rows = [r for r in records if r["study"] == study]
        factors = sorted({r["mass_factor"] for r in rows})

        def label(r: dict[str, Any]) -> str:
            return r["controller"] + ("-scaled" if r.get("gamma_mode") == "scaled" else "")

        order = {"ctc": 0, "actc": 1, "actc-scaled": 2}
        ctrls = sorted({label(r) for r in rows}, key=lambda c: (order.get(c, 9), c))
        width = 0.8 / len(ctrls)
        for i, c in enumerate(ctrls):
            vals = [next((r["rms_error_rad"] for r in rows if label(r) == c
                          and r["mass_factor"] == f), np.nan) for f in factors]
            name = {"ctc": "CTC", "actc": "ACTC (thesis Gamma = 500 I)",
                    "actc-scaled": "ACTC (Gamma_i = gamma m_i^2)"}.get(c, c)
            ax.bar(np.arange(len(factors)) + i * width, np.asarray(vals) * 180 / np.pi, width,
                   label=name)
        ax.set_xticks(np.arange(len(factors)) + width * (len(ctrls) - 1) / 2)
        ax.set_xticklabels([f"x{f:g}" for f in factors])
        ax.set_yscale("log")
        ax.set_xlabel("controller mass factor")
        ax.set_ylabel("RMS joint error [deg]")
        ax.set_title(f"{study} study")
        ax.legend()
    return _save(fig, out)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
