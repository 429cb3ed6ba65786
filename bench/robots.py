"""Real robot descriptions through soacosim, against Pinocchio on the same models.

    python bench/robots.py [--out bench/results/robots.json] [--states 50] [--repeat 5]

The robots of the example-robot-data wheel listed in tests/data/robot_corpus.py (a test
dependency: `pip install ".[test]"`). For each: what `Robot.from_urdf(file)` does with no
options (loads, or the error that says which tip to pass), then the load with the listed
tip/lock, and the worst relative difference to Pinocchio's reduced model of the same file
(pinocchio.buildReducedModel with the same joints locked at the same values) over `--states`
random states: tau (rnea), M (crba), qdd (aba), every frame pose, the flange Jacobian. Also
the forward-dynamics time per call from Python, ours / pin.aba (median of `--repeat`), the two
loops alternating. Pass: every difference <= 1e-9. Not a test: times depend on the machine.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import statistics
import sys
import timeit
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("robot_corpus",
                                               ROOT / "tests" / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

import pinocchio as pin  # noqa: E402  (after the corpus, which needs it too)

from plant import Robot  # noqa: E402


def default_load(path: Path) -> str:
    try:
        r = Robot.from_urdf(path)
    except ValueError as exc:
        text = str(exc).split(": ", 1)[-1]
        return "refused: " + (text if len(text) < 90 else text[:87] + "...")
    return f"ok ({r.dof} joints, tip {r.tip_name})"


def fd_ratio(robot: Robot, urdf: Path, repeat: int) -> tuple[float, float]:
    peer = corpus.Reduced(robot, urdf)
    rng = np.random.default_rng(0)
    q, qd, _, tau = corpus.random_state(robot, rng)
    qp = peer.q(q)
    out = np.empty(robot.dof)
    ours = lambda: robot.forward_dynamics(q, qd, tau, None, out)  # noqa: E731
    theirs = lambda: pin.aba(peer.model, peer.data, qp, qd, tau)  # noqa: E731
    number = max(1, int(0.02 / max(timeit.timeit(ours, number=200) / 200, 1e-9)))
    a, b = [], []
    for _ in range(repeat):
        a.append(timeit.timeit(ours, number=number) / number * 1e9)
        b.append(timeit.timeit(theirs, number=number) / number * 1e9)
    return statistics.median(a), statistics.median(b)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("bench/results/robots.json"))
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    if args.states < 1 or args.repeat < 1:
        print("robots.py: --states and --repeat must be >= 1", file=sys.stderr)
        return 2
    rows: list[dict[str, Any]] = []
    for name, (file, kwargs) in corpus.CORPUS.items():
        path = corpus.ROBOTS / file
        robot = corpus.load(name)
        worst = corpus.compare(robot, path, states=args.states, seed=1)
        ours, theirs = fd_ratio(robot, path, args.repeat)
        rows.append({
            "robot": name, "file": file, "options": kwargs, "default_load": default_load(path),
            "dof": robot.dof, "tip": robot.tip_name, "locked": len(robot.locked),
            "frames": len(robot.frames), "mass_kg": float(robot.masses.sum()),
            "worst_rel_diff": worst, "pass": all(v <= corpus.TOL for v in worst.values()),
            "fd_ns": ours, "pin_aba_ns": theirs, "fd_ratio": ours / theirs,
        })
    head = (f"{'robot':19s} {'dof':>3s} {'tip':30s} {'lock':>4s} {'kg':>6s} "
            + " ".join(f"{q:>11s}" for q in corpus.QUANTITIES) + f" {'FD/aba':>6s}  result")
    print(head)
    for r in rows:
        w = r["worst_rel_diff"]
        print(f"{r['robot']:19s} {r['dof']:3d} {r['tip']:30s} {r['locked']:4d} "
              f"{r['mass_kg']:6.2f} " + " ".join(f"{w[q]:11.1e}" for q in corpus.QUANTITIES)
              + f" {r['fd_ratio']:6.2f}  {'PASS' if r['pass'] else 'FAIL'}")
    print("\nwithout tip/lock options (Robot.from_urdf(file)):")
    for r in rows:
        print(f"  {r['robot']:19s} {r['default_load']}")
    print(f"\n{sum(r['pass'] for r in rows)}/{len(rows)} robots within {corpus.TOL:g} of "
          f"Pinocchio over {args.states} states each (relative, worst state)")
    doc = {"python": platform.python_version(), "pinocchio": pin.__version__,
           "states": args.states, "tolerance": corpus.TOL, "robots": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out}")
    return 0 if all(r["pass"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
