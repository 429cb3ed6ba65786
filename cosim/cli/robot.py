"""`soacosim robot info FILE.urdf`: inspect a robot description before using it.

    soacosim robot info arm.urdf [--base B] [--tip X] [--lock J=V ...] [--json]
        [--estimate-mass KG | --estimate-density KG_PER_M3] [--repair-inertia]
        [--package-dir DIR ...]

Prints the chain (joints, types, axes, ranges, speed and torque limits), the body masses and
the total, the frames, what was merged into each body and what was locked, where each
inertia comes from, and warnings (kinematics-only links, an axis that is not a unit vector, a
zero range, repaired or estimated inertias). `--json` prints the same as one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim robot` (with `info`) to the subcommands `sub`."""
    p = sub.add_parser("robot", help="inspect a robot description (URDF)",
                       description=__doc__.splitlines()[0])
    commands = p.add_subparsers(dest="robot_command", required=True, metavar="{info}")
    i = commands.add_parser("info", help="chain, limits, masses, frames, merges, locks, warnings")
    i.add_argument("file", type=Path, help="a URDF file")
    add_urdf_options(i)
    i.add_argument("--json", action="store_true", help="print JSON instead")
    i.set_defaults(func=cmd_info)
    return p


def cmd_info(args: argparse.Namespace) -> int:
    """The `robot info` handler: the summary as text or, with --json, as JSON."""
    s = summary(load_robot(args))
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    print(f"{s['name']}: {s['dof']} joints from '{s['base']}' to tip '{s['tip']}' "
          f"({s['file']})")
    head = ("joint", "type", "axis", "range", "speed", "torque", "link", "mass [kg]",
            "inertia")
    rows = [head] + [(j["joint"], j["type"], _fmt(j["axis"]), _fmt(j["range"]),
                      _fmt(j["velocity_limit"]), _fmt(j["torque_limit"]), j["link"],
                      _fmt(j["mass"]), j["inertia_source"]) for j in s["joints"]]
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    for r in rows:
        print("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    print(f"total moving mass {s['total_mass']:.6g} kg"
          + (f" + payload {s['payload_mass']:.6g} kg" if s["payload_mass"] else ""))
    print("(speed [rad/s or m/s] and torque [N m or N] 'unlimited': the URDF <limit> gives "
          "none, or 0)")
    for j in s["joints"]:
        if j["merged"]:
            print(f"merged into {j['link']}: {', '.join(j['merged'])}")
    if s["base_links"]:
        print(f"base (fixed to the world): {', '.join(s['base_links'])}")
    print(f"locked: {', '.join(f'{k}={v:g}' for k, v in s['locked'].items()) or 'none'}")
    print(f"frames: {', '.join(s['frames'])}")
    for w in s["warnings"]:
        print(f"warning: {w}")
    return 0


def add_urdf_options(p: argparse.ArgumentParser) -> None:
    """The options that select a model from a URDF (see Robot.from_urdf)."""
    p.add_argument("--tip", help="the flange link (default: tool0, or the chain's end)")
    p.add_argument("--lock", action="append", metavar="JOINT=VALUE",
                   help="hold a joint at a value (repeatable; default 0 clipped into range)")
    p.add_argument("--base", help="the chain's first link (default: the root)")
    est = p.add_mutually_exclusive_group()
    est.add_argument("--estimate-mass", type=float, metavar="KG",
                     help="estimate missing inertias from geometry, moving links total KG")
    est.add_argument("--estimate-density", type=float, metavar="KG_PER_M3",
                     help="estimate missing inertias from geometry at this density")
    p.add_argument("--repair-inertia", action="store_true",
                   help="replace non-physical inertias by the nearest consistent ones")
    p.add_argument("--package-dir", action="append", type=Path, metavar="DIR",
                   help="where package:// mesh names are found (repeatable)")


def load_robot(args: argparse.Namespace, file: str | Path | None = None) -> Any:
    """The Robot of a URDF file (`file`, default `args.file`) and the options
    add_urdf_options adds; an option the command does not have takes Robot.from_urdf's
    default (`soacosim excitation --robot FILE.urdf` has only --tip)."""
    from plant import Robot
    from plant.urdf import parse_locks

    estimate = None
    if getattr(args, "estimate_mass", None) is not None:
        estimate = {"total_mass": args.estimate_mass}
    if getattr(args, "estimate_density", None) is not None:
        estimate = {"density": args.estimate_density}
    return Robot.from_urdf(args.file if file is None else file,
                           base=getattr(args, "base", None), tip=getattr(args, "tip", None),
                           lock=parse_locks(getattr(args, "lock", None)),
                           estimate_inertia=estimate,
                           repair_inertia=getattr(args, "repair_inertia", False),
                           package_dirs=getattr(args, "package_dir", None))


def _limit(x: float) -> str | float:
    return "unlimited" if x == float("inf") else float(x)


def summary(robot: Any) -> dict[str, Any]:
    """Everything `robot info` shows, JSON-ready."""
    lim = robot.joint_limits
    placements = robot.frame_placements
    merged: dict[str, list[str]] = {"base": []}
    for name, (k, _, _) in placements.items():
        owner = "base" if k < 0 else robot.link_names[k]
        if name != owner and name != robot.tip_name:
            merged.setdefault(owner, []).append(name)
    joints = []
    for k in range(robot.dof):
        link = robot.link(k)
        lo, hi = lim.position[k]
        joints.append({
            "joint": link["joint"], "type": link["type"], "link": link["name"],
            "axis": link["axis"].tolist(),
            "range": "unlimited" if lo == -float("inf") and hi == float("inf")
            else [float(lo), float(hi)],
            "velocity_limit": _limit(lim.velocity[k]), "torque_limit": _limit(lim.torque[k]),
            "mass": link["mass"], "inertia_source": robot.inertia_source[k],
            "merged": merged.get(link["name"], []),
        })
    loaded = robot.loaded
    return {
        "name": robot.name, "file": loaded.get("urdf"), "base": loaded.get("base"),
        "tip": robot.tip_name, "dof": robot.dof, "joints": joints,
        "total_mass": float(robot.masses.sum()), "payload_mass": robot.payload.mass,
        "base_links": merged["base"], "frames": robot.frames, "locked": robot.locked,
        "inertia_repairs": robot.inertia_repairs, "warnings": loaded.get("warnings", []),
    }


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)
