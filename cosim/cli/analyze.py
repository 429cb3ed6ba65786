"""`soacosim analyze`: the linear analysis of the computed-torque loop (cosim.analysis, see
its package docstring) on the command line: flags, their checks, and the handler.

Parsing imports nothing heavy, so every `soacosim` command starts fast; the analysis
(python-control, scipy) is imported when the command runs. Every bad value is refused before
any work or output, naming its flag (or its scenario field).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .args import (
    Parser,
    nonnegative_float,
    nonnegative_int,
    numbers,
    positive_float,
)


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim analyze` to the subcommands `sub`."""
    p = sub.add_parser(
        "analyze",
        help="linear analysis of the computed-torque loop (margins, alpha_max, poles)",
        description=(
            "Linearise the computed-torque loop of the IRB 6620 (or of a scenario's "
            "controller settings): per-joint poles, damping, natural frequency, gain and "
            "phase margins, bandwidth and alpha_max (the largest tolerable mass "
            "over-estimate of the controller's model) for the sampled loop; the MIMO "
            "closed loop's eigenvalues from the plant FMU's linearisation; a small step run "
            "beside its linear prediction. Writes DIR/analysis.json and PNG figures "
            "(root_locus, bode, step, prediction) and prints a table. Command-line values "
            "override the scenario's. Exit status 1 when the loop is flagged unstable."),
    )
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario TOML file or shipped scenario name; read: [controller] "
                        "kp, kv, mass_factor, type; [plant] mass_factor (alpha = controller "
                        "/ plant mass factor), fmu; [robot] model, urdf; [master] step (the "
                        "sample time). Default: none (IRB 6620, kp=100, kv=20, Ts=1 ms, "
                        "delay 1, alpha=1)")
    p.add_argument("--kp", type=_cli_vector, default=None,
                   help="proportional gain K_p [1/s^2], one value or one per joint, "
                        "comma-separated (default 100)")
    p.add_argument("--kv", type=_cli_vector, default=None,
                   help="derivative gain K_v [1/s], one value or one per joint (default 20)")
    p.add_argument("--ts", type=positive_float, default=None,
                   help="controller sample time [s], zero-order hold (default 0.001)")
    p.add_argument("--delay", type=nonnegative_int, default=None,
                   help="computational delay in samples, z^-delay (default 1)")
    p.add_argument("--alpha", type=positive_float, default=None,
                   help="the controller model's mass factor: every mass and inertia times "
                        "alpha (default 1, the exact model)")
    p.add_argument("--q", type=numbers, default=None,
                   help="operating point joint positions [rad], comma-separated "
                        "(default: a generic pose, at rest, holding gravity)")
    p.add_argument("--step", type=nonnegative_float, default=None,
                   help="reference step on every joint for the prediction run [rad] "
                        "(default 0.01; 0 skips the run)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="length of the prediction run [s], at least delay + 2 samples "
                        "(default 1.5)")
    p.add_argument("--fmu", default=None,
                   help="plant FMU (default: fmu.default_fmu(); the core if it is unavailable)")
    p.add_argument("--core", action="store_true",
                   help="use the core's dynamics instead of the FMU (no FMU needed)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory for analysis.json and the figures")
    p.set_defaults(func=cmd_analyze)
    return p


def cmd_analyze(args: argparse.Namespace) -> int:
    """The `analyze` handler: returns the exit status (1 if the loop is flagged unstable)."""
    from fmu.description import readable_fmu
    from plant.robot import Robot

    from ..analysis.linearize import operating_point
    from ..analysis.report import DEFAULTS, _read_scenario, analyze, default_fmu_path, format_table

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    settings: dict[str, Any] = dict(DEFAULTS)
    source = {k: f"--{k}" for k in settings}   # where each setting came from, for errors
    robot = Robot.irb6620()
    notes = []
    if args.scenario is not None:
        got = _read_scenario(args.scenario)
        robot = got.pop("robot", robot)
        kind = got.pop("controller_type", "ctc")
        if kind == "actc":
            notes.append("adaptive CTC: analysed as CTC with the initial (frozen) estimates")
        elif kind != "ctc":
            notes.append(f"controller type '{kind}' is not computed torque: this is the CTC "
                         "loop with the scenario's gains")
        settings.update(got)
        field = {"kp": "[controller].kp", "kv": "[controller].kv", "ts": "[master].step",
                 "alpha": "[controller].mass_factor / [plant].mass_factor"}
        source.update({k: f"{field[k]} of {args.scenario}" for k in got if k in field})
    for key in ("kp", "kv", "ts", "delay", "alpha", "step", "duration"):
        value = getattr(args, key)
        if value is not None:
            settings[key] = value
            source[key] = f"--{key}"
    for key in ("kp", "kv"):
        _count(settings[key], robot.dof, source[key])
        v = settings[key]
        settings[key] = v[0] if isinstance(v, list) and len(v) == 1 else v
    ts, delay = float(settings["ts"]), int(settings["delay"])
    if (float(settings["step"]) > 0.0 and float(settings["duration"]) < (delay + 2) * ts
            and _step_run_happens(settings, robot.dof)):
        # the controller's first effect on q is delay + 2 samples after the step; a shorter
        # run compares nothing and would report a 0 % deviation
        raise ValueError(f"{source['duration']} = {settings['duration']} s is shorter than "
                         f"delay + 2 = {delay + 2} samples of {ts} s: the loop would not "
                         "respond to the step within the run (use --step 0 to skip the run)")
    if args.q is not None:
        try:
            operating_point(robot, args.q)
        except ValueError as exc:
            raise ValueError(f"--q: {exc}") from None
    if args.core:
        fmu_path = None
    elif args.fmu is not None:
        fmu_path = readable_fmu(args.fmu, "--fmu")
    elif settings.get("fmu") is not None:
        fmu_path = readable_fmu(settings["fmu"], f"[plant].fmu of {args.scenario}")
    elif "fmu" in settings:
        fmu_path = None                 # a URDF robot without its own FMU
    else:
        fmu_path = default_fmu_path()
    res = analyze(robot, kp=settings["kp"], kv=settings["kv"], ts=ts, delay=delay,
                  alpha=float(settings["alpha"]), q=args.q, fmu_path=fmu_path,
                  step=float(settings["step"]), duration=float(settings["duration"]),
                  out_dir=args.out, notes=notes)
    print(format_table(res))
    unstable = any("UNSTABLE" in f for f in res["flags"])
    return 1 if unstable else 0


def _cli_vector(text: str) -> list[float]:
    """Finite numbers, comma-separated (gains may be negative: that loop is analysed and
    flagged unstable)."""
    return numbers(text)


def _count(value: Any, n: int, name: str) -> None:
    size = len(value) if isinstance(value, list) else 1
    if size not in (1, n):
        raise ValueError(f"{name} needs 1 or {n} values, got {size}")


def _step_run_happens(settings: dict[str, Any], n: int) -> bool:
    """analyze() runs the step only when every per-joint sampled loop is stable."""
    import numpy as np

    from ..analysis.loop import joint_loop

    kp = np.broadcast_to(np.asarray(settings["kp"], dtype=float), (n,))
    kv = np.broadcast_to(np.asarray(settings["kv"], dtype=float), (n,))
    return all(joint_loop(kp[j], kv[j], alpha=float(settings["alpha"]),
                          ts=float(settings["ts"]), delay=int(settings["delay"])).stable
               for j in range(n))


def main(argv: Sequence[str] | None = None) -> int:
    """`soacosim analyze ...` alone, without the other commands: `argv` as for
    `soacosim` (["analyze", ...]); returns the exit status."""
    parser = Parser(prog="soacosim")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:     # a bad flag (one line on stderr) or --help
        return int(exc.code or 0)
    try:
        return int(args.func(args))
    except (ValueError, OSError) as exc:
        print(f"soacosim analyze: error: {exc}", file=sys.stderr)
        return 2
