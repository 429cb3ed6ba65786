"""`soacosim excitation --out FILE`: optimise an excitation trajectory for a robot's adaptive
law and write it as a trajectory file (cosim/scenario/trajectory_files.py)."""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path
from typing import Any

from ..scenario.trajectory_files import (
    COMPARE_SAMPLES_PER_S,
    FILE_KIND,
    FILE_VERSION,
    SHIPPED_COMMAND,
    SINES_WINDOW_S,
)
from .robot import load_robot


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim excitation` to the subcommands `sub`."""
    p = sub.add_parser(
        "excitation", help="optimise an excitation trajectory (Fourier series) for a robot",
        description="Find the coefficients of a periodic Fourier-series trajectory that "
                    "minimise the condition number of the stacked regressor of the adaptive "
                    "law (controllers.optimise_excitation), within the joint ranges, speed "
                    "and torque limits, starting at rest; write them as JSON for "
                    "[trajectory] type = \"excitation\", file = FILE. Deterministic for a "
                    "given --seed.",
        epilog=f"The shipped IRB 6620 set: {SHIPPED_COMMAND}")
    p.add_argument("--robot", default="irb6620",
                   help="'irb6620' (default) or a URDF file (with --tip)")
    p.add_argument("--tip", default=None, help="URDF: the flange link")
    p.add_argument("--out", required=True, help="JSON file to write (replaced if it exists)")
    p.add_argument("--harmonics", type=int, default=5, help="harmonics per joint (default 5)")
    p.add_argument("--period", type=float, default=10.0,
                   help="period of the trajectory, s (default 10: two periods in a 20 s run)")
    p.add_argument("--samples", type=int, default=100,
                   help="regressor samples over one period (default 100)")
    p.add_argument("--regressor", choices=("masses", "full"), default="masses",
                   help="masses: the masses-only regressor of the adaptive law (default); "
                        "full: the ten-parameter one, on its base parameters")
    p.add_argument("--position-margin", type=float, default=0.1, metavar="RAD",
                   help="distance kept from each end of a joint range (default 0.1 rad)")
    p.add_argument("--speed-fraction", type=float, default=0.8,
                   help="share of the axis speed limits allowed (default 0.8)")
    p.add_argument("--torque-factor", type=float, default=2.0,
                   help="the torque check uses the model with every mass times this "
                        "(default 2: the study's heaviest controller model)")
    p.add_argument("--torque-fraction", type=float, default=0.8,
                   help="share of the torque limits allowed (default 0.8)")
    p.add_argument("--min-height", type=float, default=0.5, metavar="M",
                   help="lowest flange height above the base frame, m (default 0.5; "
                        "negative: no check)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    p.add_argument("--starts", type=int, default=3, help="random starts (default 3)")
    p.add_argument("--maxiter", type=int, default=100,
                   help="SLSQP iterations per start (default 100)")
    p.set_defaults(func=cmd_excitation)
    return p


def cmd_excitation(args: argparse.Namespace) -> int:
    """The `excitation` handler: writes the file; exit 1 when no finite condition number was
    reached, 2 for a bad --out."""
    from controllers import optimise_excitation

    from ..results.outputs import atomic_write_json

    robot = _robot(args)
    out = Path(args.out)
    if out.is_dir():
        print(f"soacosim excitation: --out {out}: is a directory, give a file name",
              file=sys.stderr)
        return 2
    ex = optimise_excitation(
        robot, harmonics=args.harmonics, period=args.period, samples=args.samples,
        regressor=args.regressor, position_margin=args.position_margin,
        speed_fraction=args.speed_fraction, torque_factor=args.torque_factor,
        torque_fraction=args.torque_fraction,
        min_height=None if args.min_height < 0 else args.min_height,
        seed=args.seed, starts=args.starts, maxiter=args.maxiter)
    doc: dict[str, Any] = {"kind": FILE_KIND, "version": FILE_VERSION,
                           "command": command_of(args),
                           "robot": robot.name, "dof": robot.dof, **ex.to_dict()}
    if robot.name == "ABB IRB 6620-150/2.2":
        doc["condition_joint_sines"] = sines_condition(robot, args.regressor)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, doc)
    tr = ex.trajectory
    P, V, _ = tr.amplitude_bounds()
    print(f"excitation for {robot.name}: {ex.settings['harmonics']} harmonics of "
          f"{1.0 / tr.period:.3g} Hz (period {tr.period:g} s), {args.regressor} regressor")
    print(f"condition number {ex.condition:.4g} (best start's initial guess "
          f"{ex.condition_start:.4g}" + (f"; the joint-sine preset over {SINES_WINDOW_S:g} s: "
                                        f"{doc['condition_joint_sines']:.4g}"
                                        if "condition_joint_sines" in doc else "") + ")")
    for j, jn in enumerate(robot.joint_names):
        print(f"  {jn:10s} q0 {tr.parameters['q0'][j]:+.3f} rad, |q - q0| <= {P[j]:.3f} rad, "
              f"|qd| <= {V[j]:.3f} rad/s")
    print(f"{ex.evaluations} evaluations, {ex.seconds:.1f} s; {ex.message}")
    print(f"written to {out}")
    return 0 if math.isfinite(ex.condition) else 1


def _robot(args: argparse.Namespace) -> Any:
    from plant import Robot

    if args.robot == "irb6620":
        return Robot.irb6620()
    p = Path(args.robot)
    if p.suffix.lower() != ".urdf" or not p.is_file():
        raise ValueError(f"--robot {args.robot}: expected 'irb6620' or a URDF file")
    return load_robot(args, p)


def sines_condition(robot: Any, regressor: str = "masses") -> float:
    """The criterion of the IRB 6620 joint-sine preset over its 20 s period (the
    comparison the file records)."""
    import numpy as np

    from controllers import JointSines, regressor_condition

    times = np.arange(int(SINES_WINDOW_S * COMPARE_SAMPLES_PER_S)) / COMPARE_SAMPLES_PER_S
    return regressor_condition(robot, JointSines.irb6620_default(), times,
                               regressor=regressor)


OPTIONS = ("robot", "tip", "out", "harmonics", "period", "samples", "regressor",
           "position_margin", "speed_fraction", "torque_factor", "torque_fraction",
           "min_height", "seed", "starts", "maxiter")


def command_of(args: argparse.Namespace) -> str:
    """The full command, every option spelled out (the file records how to remake it)."""
    words = ["soacosim", "excitation"]
    for key in OPTIONS:
        value = getattr(args, key)
        if value is not None:
            words += [f"--{key.replace('_', '-')}", str(value)]
    return shlex.join(words)
