"""Per-call time of the SOA core against Pinocchio, from Python, on the same models.

    python bench/dynamics.py [--out bench/results/dynamics.json] [--repeat 7] [--sizes 6 12 24 48]

For n = 6 (the IRB 6620) and random chains of 12, 24 and 48 joints, each model is
written with Robot.to_urdf and loaded into Pinocchio with pin.buildModelFromUrdf, so
both libraries evaluate the same robot. Timed from Python, timeit-style (median over
`--repeat` repeats of a loop sized to ~20 ms): inverse dynamics (pin.rnea), mass
matrix (pin.crba), forward dynamics (pin.aba) and the full regressor
(pin.computeJointTorqueRegressor); the ratio is ours / Pinocchio's. Also the C++-only
time of our core (Core.time_native: a loop inside C++, ns per call), median of
`--repeat` runs. Our and Pinocchio's timing loops alternate, so a change in machine load
during the run affects both sides of a ratio alike. Not a test: the numbers depend on
the machine and its load.

Targets (issue 2): every Python-level ratio <= 1.0; C++ forward dynamics at 6 DOF
<= 1.5 us; C++ time at 48 DOF <= 10x the time at 6 DOF for inverse and forward dynamics.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import timeit
from pathlib import Path
from typing import Any

try:
    import _unshadow  # noqa: F401 - first: only the installed packages are measured
except ModuleNotFoundError:  # a spawned worker (Dask, multiprocessing) re-running this file:
    pass                     # its sys.path is the parent's, already without bench/
import numpy as np

from plant import Robot
from plant.robot import check_inertia

SIZES = (6, 12, 24, 48)
ALGORITHMS = ("inverse_dynamics", "mass_matrix", "forward_dynamics", "regressor")
PEER_CALL = {
    "inverse_dynamics": "pin.rnea",
    "mass_matrix": "pin.crba",
    "forward_dynamics": "pin.aba",
    "regressor": "pin.computeJointTorqueRegressor",
}
TARGET_FD_6_NS = 1500.0
TARGET_GROWTH = 10.0


def random_chain(n: int, seed: int) -> Robot:
    """A random revolute chain: random axes, link vectors, joint-frame rotations, masses,
    CoMs and physically consistent inertias; finite limits (Pinocchio then keeps one
    coordinate per joint)."""
    rng = np.random.default_rng(seed)

    def rotation() -> np.ndarray:
        Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
        Q = Q @ np.diag(np.sign(np.diag(R)))
        return Q if np.linalg.det(Q) > 0 else -Q

    mass = rng.uniform(0.5, 8.0, n)
    inertia = []
    for m in mass:
        second = m * rng.uniform(0.05, 1.0, 3) * 0.01  # integrals of x^2, y^2, z^2 dm
        R = rotation()
        inertia.append(R @ np.diag([second[1] + second[2], second[0] + second[2],
                                    second[0] + second[1]]) @ R.T)
        check_inertia(m, inertia[-1], "random link")
    return Robot(
        name=f"random{n}",
        link_names=[f"link{k + 1}" for k in range(n)],
        joint_names=[f"joint{k + 1}" for k in range(n)],
        joint_types=["revolute"] * n,
        joint_origin=rng.uniform(-0.3, 0.3, (n, 3)),
        joint_rotation=[rotation() for _ in range(n)],
        axis=rng.normal(size=(n, 3)),
        mass=mass,
        com=rng.uniform(-0.15, 0.15, (n, 3)),
        inertia=inertia,
        tip_origin=(0.0, 0.0, 0.1),
        position_limits=np.tile([-3.0, 3.0], (n, 1)),
        velocity_limits=np.full(n, 2.0),
        torque_limits=np.full(n, 500.0),
    )


def loop_size(timer: timeit.Timer, budget_s: float) -> int:
    number = 1
    while timer.timeit(number) < budget_s / 4:
        number *= 4
    return max(1, int(number * budget_s / max(timer.timeit(number), 1e-9)))


def paired_ns(ours: Any, peer: Any, repeat: int, budget_s: float = 0.02) -> tuple[float, float]:
    """Per-call ns of two callables, median over `repeat` loops of ~budget_s each. The
    loops alternate (ours, peer, ours, ...) so both see the same machine load."""
    timers = (timeit.Timer(ours), timeit.Timer(peer))
    numbers = [loop_size(t, budget_s) for t in timers]
    runs: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeat):
        for t, number, out in zip(timers, numbers, runs, strict=True):
            out.append(t.timeit(number) / number * 1e9)
    return statistics.median(runs[0]), statistics.median(runs[1])


def native_table(robots: list[Robot], repeat: int, budget_s: float = 0.02
                 ) -> list[dict[str, float]]:
    """C++-only ns per call (Core.time_native) of every algorithm and robot, median of
    `repeat` rounds; each round visits every robot, so load changes hit all sizes alike
    (the 48-vs-6 growth targets compare sizes)."""
    reps = {}
    for i, robot in enumerate(robots):
        for alg in ALGORITHMS:
            r = 100
            while robot._core.time_native(alg, r) * r * 1e-9 < budget_s / 4:
                r *= 4
            reps[i, alg] = r
    runs: dict[tuple[int, str], list[float]] = {key: [] for key in reps}
    for _ in range(repeat):
        for (i, alg), r in reps.items():
            runs[i, alg].append(robots[i]._core.time_native(alg, r))
    return [{alg: statistics.median(runs[i, alg]) for alg in ALGORITHMS}
            for i in range(len(robots))]


def bench_model(robot: Robot, urdf: Path, repeat: int, pin: Any) -> dict[str, Any]:
    model = pin.buildModelFromUrdf(str(urdf))
    model.gravity = pin.Motion(np.asarray(robot.gravity, float), np.zeros(3))
    data = model.createData()
    n = robot.dof
    rng = np.random.default_rng(n)
    lim = robot.joint_limits.position
    q = rng.uniform(lim[:, 0], lim[:, 1])
    qd, qdd = rng.normal(size=n), rng.normal(size=n)
    tau = robot.inverse_dynamics(q, qd, qdd)
    # Same inputs and same outputs (checked), so the timings compare like with like.
    assert np.allclose(pin.rnea(model, data, q, qd, qdd), tau, rtol=1e-9, atol=1e-9)
    ours = {
        "inverse_dynamics": lambda: robot.inverse_dynamics(q, qd, qdd),
        "mass_matrix": lambda: robot.mass_matrix(q),
        "forward_dynamics": lambda: robot.forward_dynamics(q, qd, tau),
        "regressor": lambda: robot.regressor(q, qd, qdd),
    }
    peer = {
        "inverse_dynamics": lambda: pin.rnea(model, data, q, qd, qdd),
        "mass_matrix": lambda: pin.crba(model, data, q),
        "forward_dynamics": lambda: pin.aba(model, data, q, qd, tau),
        "regressor": lambda: pin.computeJointTorqueRegressor(model, data, q, qd, qdd),
    }
    out: dict[str, Any] = {"dof": n, "model": robot.name}
    for alg in ALGORITHMS:
        t_ours, t_pin = paired_ns(ours[alg], peer[alg], repeat)
        out[alg] = {
            "python_ns": t_ours,
            "pinocchio_python_ns": t_pin,
            "ratio": t_ours / t_pin,
        }
    return out


def check_targets(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_n = {row["dof"]: row for row in rows}
    checks = []
    for row in rows:
        for alg in ALGORITHMS:
            checks.append({"target": f"python ratio {alg} n={row['dof']} <= 1.0",
                           "value": row[alg]["ratio"], "ok": row[alg]["ratio"] <= 1.0})
    if 6 in by_n:
        fd6 = by_n[6]["forward_dynamics"]["native_ns"]
        checks.append({"target": "C++ forward dynamics n=6 <= 1500 ns", "value": fd6,
                       "ok": fd6 <= TARGET_FD_6_NS})
    if 6 in by_n and 48 in by_n:
        for alg in ("inverse_dynamics", "forward_dynamics"):
            growth = by_n[48][alg]["native_ns"] / by_n[6][alg]["native_ns"]
            checks.append({"target": f"C++ {alg} time(48) / time(6) <= 10", "value": growth,
                           "ok": growth <= TARGET_GROWTH})
    return checks


def print_table(rows: list[dict[str, Any]], checks: list[dict[str, Any]]) -> None:
    short = {"inverse_dynamics": "ID (rnea)", "mass_matrix": "M (crba)",
             "forward_dynamics": "FD (aba)", "regressor": "Y (regressor)"}
    print(f"{'n':>3} {'algorithm':<14} {'ours py [ns]':>13} {'pin py [ns]':>12} "
          f"{'ratio':>6} {'ours C++ [ns]':>14}")
    for row in rows:
        for alg in ALGORITHMS:
            r = row[alg]
            print(f"{row['dof']:>3} {short[alg]:<14} {r['python_ns']:>13.0f} "
                  f"{r['pinocchio_python_ns']:>12.0f} {r['ratio']:>6.2f} {r['native_ns']:>14.0f}")
    print()
    for c in checks:
        print(f"  [{'ok' if c['ok'] else 'MISSED'}] {c['target']}: {c['value']:.3g}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 2)[2])
    parser.add_argument("--out", type=Path, default=Path("bench/results/dynamics.json"),
                        help="JSON output file (default: %(default)s)")
    parser.add_argument("--repeat", "--repeats", type=int, default=7,
                        help="timing repeats per measurement, the median is kept (default 7)")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES),
                        help="chain sizes; 6 is the IRB 6620 (default: 6 12 24 48)")
    args = parser.parse_args(argv)
    if args.repeat < 1 or any(n < 1 for n in args.sizes):
        parser.error("--repeat and --sizes must be positive")
    try:
        import pinocchio as pin
    except ImportError:
        print("bench/dynamics.py needs Pinocchio: pip install pin", file=sys.stderr)
        return 2
    rows = []
    robots = [Robot.irb6620() if n == 6 else random_chain(n, seed=n) for n in args.sizes]
    with tempfile.TemporaryDirectory() as tmp:
        for robot in robots:
            urdf = robot.to_urdf(Path(tmp) / f"chain{robot.dof}.urdf")
            rows.append(bench_model(robot, urdf, args.repeat, pin))
    for row, native in zip(rows, native_table(robots, args.repeat), strict=True):
        for alg in ALGORITHMS:
            row[alg]["native_ns"] = native[alg]
    checks = check_targets(rows)
    print_table(rows, checks)
    result = {
        "command": "python bench/dynamics.py",
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "system": platform.platform()},
        "pinocchio": pin.__version__,
        "peer_calls": PEER_CALL,
        "repeat": args.repeat,
        "rows": rows,
        "targets": checks,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
