"""What the Jacobi algorithm costs on the shipped CTC loop: the settled tracking error of the
ordered master against jacobi (every block on the previous communication point's outputs),
for the given scenarios over their duration or --duration seconds.

    python bench/master_algorithm.py joint_ctc_x1.5 joint_actc-recommended_x1.5 --duration 20

Prints one line per scenario and algorithm: the settled RMS error (rad, the run summary's
`rms_error_settled_rad`) and the whole-run maximum error.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cosim.scenario import SCENARIO_DIR, load  # noqa: E402
from cosim.studies.runner import run_scenario  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="+", help="shipped scenario names")
    ap.add_argument("--duration", type=float, default=None, help="seconds [the scenario's]")
    args = ap.parse_args(argv)
    for name in args.scenarios:
        sc = load(Path(SCENARIO_DIR) / f"{name}.toml")
        if args.duration is not None:
            sc = sc.with_changes(master={"duration": args.duration})
        for algorithm in ("ordered", "jacobi"):
            t = time.perf_counter()
            _, rec = run_scenario(sc.with_changes(master={"algorithm": algorithm}),
                                  progress=False)
            print(f"{name:32s} {algorithm:8s} settled RMS {rec['rms_error_settled_rad']:.4e} "
                  f"rad  max {rec['max_error_rad']:.4e} rad  ({time.perf_counter() - t:.1f} s)",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
