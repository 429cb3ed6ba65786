"""Per-step cost of the controller blocks on the IRB 6620, and the share spent in the
SOA core's own calls (the same calls timed alone, in the same run).

    python bench/controllers.py [--reps 20000] [--repeats 5]
                                [--json bench/results/controllers.json]

Target (issue 4): ACTC <= 20 us per step including the regressor, Python glue under half.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

try:
    import _unshadow  # noqa: F401 - first: only the installed packages are measured
except ModuleNotFoundError:  # a spawned worker (Dask, multiprocessing) re-running this file:
    pass                     # its sys.path is the parent's, already without bench/
import numpy as np

from controllers import (
    AdaptiveCTC,
    EllipseTrajectory,
    InverseDynamicsInnerLoop,
    JointSines,
    PDOuterLoop,
    SlotineLi,
    TorqueLimit,
)
from plant.robot import Robot


def per_call_us(fn: Callable[[], object], reps: int, repeats: int = 5) -> float:
    """Best-of-`repeats` mean time of fn() in microseconds."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        best = min(best, time.perf_counter() - t0)
    return best / reps * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20000, help="calls per timing loop [20000]")
    ap.add_argument("--repeats", type=int, default=5, help="timing loops, the best is kept [5]")
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "controllers.json"))
    args = ap.parse_args()
    if args.reps < 1 or args.repeats < 1:
        ap.error("--reps and --repeats must be >= 1")
    reps = args.reps

    robot = Robot.irb6620()
    model = robot.scaled(1.5)
    n = robot.dof
    m0 = model.masses
    traj = JointSines.irb6620_default()
    d = traj.outputs(1.234, {})
    x = {k: d[k].copy() for k in ("q_d", "qd_d", "qdd_d")}
    x["q"] = x["q_d"] - 0.01
    x["qd"] = x["qd_d"] + 0.02
    x["qdd"] = x["qdd_d"] - 0.1

    outer = PDOuterLoop(100.0, 20.0, dof=n)
    inner = InverseDynamicsInnerLoop(model)
    inner_in = {"u": outer.outputs(0.0, x)["u"], "q": x["q"], "qd": x["qd"]}
    actc = AdaptiveCTC(model, 100.0, 20.0, AdaptiveCTC.gamma_scaled(m0, 5.0), 0.1 * m0, 3 * m0)
    # the recommended default: composite least squares on the prediction error (issue 12)
    actc_ls = AdaptiveCTC(model, 100.0, 20.0, 0.0, 0.1 * m0, 10 * m0, adaptation="composite")
    K_D = 10.0 * np.diag(model.mass_matrix(x["q"]))
    sl = SlotineLi(model, 10.0, K_D, AdaptiveCTC.gamma_scaled(m0, 0.5), 0.1 * m0, 3 * m0)
    limit = TorqueLimit.for_robot(robot)
    lim_in = {"tau_in": inner.outputs(0.0, inner_in)["tau"]}
    ellipse = EllipseTrajectory.irb6620_default(robot)

    # the core calls each block makes, with the same arguments, timed alone
    q, qd, u, qdd = x["q"], x["qd"], inner_in["u"], x["qdd"]
    buf, W = np.empty(n), np.empty((n, n))
    scale = np.ones(len(model.mass_parameters))

    def core_ctc() -> None:
        model.inverse_dynamics(q, qd, u, None, buf)

    kernel = actc._kernel  # the compiled step (None in a build without it)
    tau_buf, mhat_buf = np.empty(n), np.empty(len(m0))

    def core_actc() -> None:
        if kernel is not None:  # the whole law in one compiled call each way
            kernel.outputs(x["q_d"], x["qd_d"], x["qdd_d"], q, qd, tau_buf, mhat_buf)
            kernel.update(q, qd, qdd)
        else:
            model.mass_regressor(q, qd, u, W)
            model.mass_regressor(q, qd, qdd, W)
            model.mass_solve(q, u, scale, buf)  # M_hat^-1 B^T P psi of the update

    def core_sl() -> None:
        model.mass_regressor(q, qd, u, W)
        model.mass_regressor(q, qd, qdd, W)

    def ctc_step() -> None:
        outer.outputs(0.0, x)
        inner.outputs(0.0, inner_in)

    def actc_step() -> None:
        actc.outputs(0.0, x)
        actc.update(0.0, x)

    def actc_ls_step() -> None:
        actc_ls.outputs(0.0, x)
        actc_ls.update(0.0, x)

    kernel_ls = actc_ls._kernel

    def core_actc_ls() -> None:
        if kernel_ls is not None:
            kernel_ls.outputs(x["q_d"], x["qd_d"], x["qdd_d"], q, qd, tau_buf, mhat_buf)
            kernel_ls.update(q, qd, qdd)
        else:
            model.mass_regressor(q, qd, u, W)
            model.mass_regressor(q, qd, qdd, W)

    def sl_step() -> None:
        sl.outputs(0.0, x)
        sl.update(0.0, x)

    # the same algorithms timed inside C++ (no Python crossing), when the build has it
    def native(which: str) -> float | None:
        try:
            return model._core.time_native(which, reps) / 1e3
        except (TypeError, AttributeError, ValueError):
            return None

    nat = {k: native(k) for k in ("inverse_dynamics", "mass_regressor", "mass_solve")}

    def native_sum(parts: dict[str, int]) -> float | None:
        if any(nat[k] is None for k in parts):
            return None
        return sum(nat[k] * c for k, c in parts.items())

    rows = []
    for label, step, core, ncore, parts in (
        ("CTC pair (outer + inner outputs)", ctc_step, core_ctc, "1 ID", {"inverse_dynamics": 1}),
        ("ACTC (outputs + update)", actc_step, core_actc,
         "compiled step: 2 W + 1 M^-1 b" if kernel is not None else "2 W + 1 M^-1 b",
         {"mass_regressor": 2, "mass_solve": 1}),
        ("ACTC composite LS (outputs + update)", actc_ls_step, core_actc_ls,
         "compiled step: 2 W + LS step" if kernel_ls is not None else "2 W",
         {"mass_regressor": 2}),
        ("Slotine-Li (outputs + update)", sl_step, core_sl, "2 W", {"mass_regressor": 2}),
        ("TorqueLimit outputs", lambda: limit.outputs(0.0, lim_in), None, "-", {}),
        ("JointSines outputs", lambda: traj.outputs(1.234, {}), None, "-", {}),
        ("EllipseTrajectory outputs", lambda: ellipse.outputs(1.234, {}), None, "-", {}),
    ):
        total = per_call_us(step, reps, args.repeats)
        core_us = per_call_us(core, reps, args.repeats) if core is not None else 0.0
        nat_us = native_sum(parts) if parts else 0.0
        rows.append({
            "block": label,
            "us_per_step": round(total, 3),
            "core_us": round(core_us, 3),
            "glue_us": round(total - core_us, 3),
            "core_calls": ncore,
            "glue_share": round((total - core_us) / total, 3),
            "core_native_us": None if nat_us is None else round(nat_us, 3),
        })

    w = max(len(r["block"]) for r in rows)
    print(f"{'block':<{w}}  {'us/step':>8}  {'core us':>8}  {'glue us':>8}  {'glue %':>6}  "
          f"{'C++ us':>7}  core calls")
    for r in rows:
        cn = r["core_native_us"]
        print(f"{r['block']:<{w}}  {r['us_per_step']:8.2f}  {r['core_us']:8.2f}  "
              f"{r['glue_us']:8.2f}  {100 * r['glue_share']:6.1f}  "
              f"{'n/a' if cn is None else f'{cn:.2f}':>7}  {r['core_calls']}")
    print("core us = the block's core calls made from Python (binding + C++), timed alone;"
          " C++ us = the same algorithms timed inside C++ (Core.time_native)")
    actc_row = rows[1]
    verdict = (actc_row["us_per_step"] <= 20.0, actc_row["glue_share"] < 0.5)
    print(f"ACTC target <= 20 us: {'met' if verdict[0] else 'MISSED'}; glue under half: "
          f"{'met' if verdict[1] else 'MISSED'}")
    out = {
        "robot": robot.name,
        "reps": reps,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "numpy": np.__version__,
        "rows": rows,
        "actc_target_met": {"le_20us": verdict[0], "glue_under_half": verdict[1]},
    }
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
