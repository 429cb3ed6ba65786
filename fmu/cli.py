"""`soacosim fmu ...`: build, inspect and validate robot FMUs.

    soacosim fmu build --robot irb6620 --out IRB6620.fmu
    soacosim fmu build --urdf arm.urdf --out arm.fmu
    soacosim fmu build --fmi 2,3 --out IRB6620.fmu     # also IRB6620_fmi3.fmu (FMI 3.0)
    soacosim fmu info IRB6620.fmu
    soacosim fmu validate IRB6620.fmu

`register(subparsers)` adds the `fmu` command to an argparse parser (cosim/cli/__init__.py);
`python -m fmu ...` runs it alone.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import NoReturn

from .description import readable_fmu, unit_of

ROBOTS = ("irb6620",)
PLATFORMS = ("linux64", "win64", "darwin64")  # fmu.PLATFORMS (not imported: startup time)
PLATFORMS3 = (*PLATFORMS, "aarch64-darwin")   # fmu.PLATFORMS3 (FMI 3.0)


class _Parser(argparse.ArgumentParser):
    """One-line errors (`python -m fmu`; under `soacosim` the parser is cosim's own)."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be finite numbers, got {text!r}")
    return values


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def fmi_versions(text: str) -> list[int]:
    """--fmi: '2', '3' or '2,3' -> [2], [3], [2, 3]; ValueError naming the flag."""
    words = [w.strip() for w in text.split(",")]
    if not words or any(w not in ("2", "3") for w in words) or len(set(words)) != len(words):
        raise ValueError(f"--fmi: expected 2, 3 or 2,3, got {text!r}")
    return sorted(int(w) for w in words)


def fmu_paths(out: Path, versions: list[int]) -> dict[int, Path]:
    """The file of each version: --out itself for one version; with 2,3 the FMI 3.0 FMU
    goes beside it as <stem>_fmi3.fmu."""
    if len(versions) == 1:
        return {versions[0]: out}
    return {2: out, 3: out.with_name(out.stem + "_fmi3" + out.suffix)}


def cmd_build(args: argparse.Namespace) -> int:
    from plant import Robot

    from . import build

    versions = fmi_versions(args.fmi)
    if args.out.is_dir():
        raise ValueError(f"--out {args.out}: is a directory; give the .fmu file to write")
    if (args.tip or args.lock or args.repair_inertia) and not args.urdf:
        raise ValueError("fmu build: --tip, --lock and --repair-inertia need --urdf")
    if args.urdf:
        from plant.urdf import parse_locks

        robot = Robot.from_urdf(args.urdf, tip=args.tip, lock=parse_locks(args.lock),
                                repair_inertia=args.repair_inertia)
    else:
        robot = Robot.irb6620()
    if args.q0 is not None and len(args.q0) != robot.dof:
        raise ValueError(f"--q0 needs {robot.dof} values (one per joint), got {len(args.q0)}")
    plats = args.platforms
    if plats is not None and 2 in versions and 3 not in versions:
        extra = [p for p in plats if p not in PLATFORMS]
        if extra:
            print(f"soacosim fmu build: --platforms: {', '.join(extra)} only with --fmi 3",
                  file=sys.stderr)
            return 2
    for fmi, out in fmu_paths(args.out, versions).items():
        chosen = None if plats is None else [p for p in plats if fmi == 3 or p in PLATFORMS]
        try:
            path = build(robot, out, q0=args.q0, h_internal=args.h_internal, fmi=fmi,
                         platforms=chosen, sources=not args.no_sources)
        except (OSError, ValueError) as exc:  # nothing is left behind (fmu.description)
            print(f"soacosim fmu build: {exc}", file=sys.stderr)
            return 2
        what = ", ".join(chosen if chosen is not None else
                         PLATFORMS3 if fmi == 3 else PLATFORMS)
        print(f"wrote {path} ({robot.name}, {robot.dof} joints, FMI {fmi}.0; binaries: "
              f"{what or 'none'}{'' if args.no_sources else '; sources'})")
    return 0


def _platforms(text: str) -> list[str]:
    names = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in names if p not in PLATFORMS3]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown platform(s) {', '.join(bad)} (known: {', '.join(PLATFORMS3)})")
    return names


def cmd_info(args: argparse.Namespace) -> int:
    from fmpy import read_model_description

    from .description import read_fingerprint

    path = readable_fmu(args.file)
    try:
        md = read_model_description(str(path))
    except Exception as exc:   # noqa: BLE001 - fmpy raises bare Exception on a bad XML
        raise ValueError(f"{path}: not a valid FMU model description: {exc}") from None
    print(f"{md.modelName}  (FMI {md.fmiVersion}, GUID {md.guid})")
    fp = read_fingerprint(args.file)
    if fp is not None:
        print(f"robot: {fp['name']}, {fp['dof']} joints, fingerprint {fp['robot']} "
              f"(geometry {fp['geometry']}, parameters {fp['parameters']})")
    kinds = [k for k, v in (("co-simulation", md.coSimulation),
                            ("model exchange", md.modelExchange)) if v is not None]
    print("interfaces: " + ", ".join(kinds))
    rows = [("name", "causality", "variability", "unit", "start", "description")]
    for v in md.modelVariables:
        if args.causality and v.causality != args.causality:
            continue
        rows.append((v.name, v.causality, v.variability, unit_of(v) or "",
                     "" if v.start is None else str(v.start), v.description or ""))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r[:5], widths, strict=True)) + "  " + r[5])
    print(f"{len(rows) - 1} variables")
    source = _source(args.file)
    if source:
        locks = ", ".join(f"{k}={v:g}" for k, v in source.get("lock", {}).items()) or "none"
        print(f"built from {source.get('urdf')}: tip {source.get('tip')}, locked {locks}")
    return 0


def _source(path: Path) -> dict:
    """What `build` recorded about the robot's URDF (resources/source.json), if anything."""
    import json
    import zipfile

    with zipfile.ZipFile(path) as z:
        if "resources/source.json" not in z.namelist():
            return {}
        return json.loads(z.read("resources/source.json"))


def cmd_validate(args: argparse.Namespace) -> int:
    """fmpy's checks, then the FMU's own checks of its start values (an instance from the
    whole unpacked FMU, which reads its modelDescription.xml), then a short CS and ME run;
    1 with one line per problem."""
    import numpy as np
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu

    from .check import read_description, start_problems

    if args.step > args.stop_time:
        raise ValueError(f"--step {args.step} must not exceed --stop-time {args.stop_time}")
    path = readable_fmu(args.file)
    try:
        md = read_description(path)
    except ValueError as exc:
        print(f"problem: {exc}")
        return 1
    problems = validate_fmu(str(path)) or start_problems(path, md)
    for p in problems:
        print(f"problem: {p}")
    if problems:
        return 1
    print("fmpy.validate_fmu: no problems; the FMU accepts its start values")
    fmi3 = md.fmiVersion.startswith("3.")
    q1 = "q" if fmi3 else "q[1]"  # FMI 3.0: the array q
    for kind in ("CoSimulation", "ModelExchange"):
        res = simulate_fmu(str(path), fmi_type=kind, stop_time=args.stop_time,
                           output_interval=args.step,
                           output=["q", "qdd"] if fmi3 else ["q[1]", "qdd[1]"])
        q = np.asarray(res[q1]).reshape(len(res), -1)[:, 0]
        if not np.all(np.isfinite(q)):
            print(f"{kind}: non-finite output")
            return 1
        print(f"{kind}: {len(res)} samples to t = {res['time'][-1]:g} s, q[1] = {q[-1]:.6g}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the `fmu` command (with build / info / validate) to `subparsers`."""
    p = subparsers.add_parser("fmu", help="build, inspect and validate robot FMUs",
                              description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="fmu_command", required=True, metavar="{build,info,validate}")

    b = sub.add_parser("build", help="write a robot FMU (CS + ME, FMI 2.0 and/or 3.0)")
    src = b.add_mutually_exclusive_group()
    src.add_argument("--robot", choices=ROBOTS, default="irb6620", help="a built-in robot")
    src.add_argument("--urdf", type=Path, help="a serial-chain URDF file")
    b.add_argument("--tip", help="with --urdf: the flange link (see soacosim robot info)")
    b.add_argument("--lock", action="append", metavar="JOINT=VALUE",
                   help="with --urdf: hold a joint at a value (repeatable)")
    b.add_argument("--repair-inertia", action="store_true",
                   help="with --urdf: use the nearest consistent inertia for non-physical ones")
    b.add_argument("--out", type=Path, required=True, help="the .fmu to write")
    b.add_argument("--q0", type=_floats, help="start value of q0, e.g. '0,0.5,0,0,0,0'")
    b.add_argument("--h-internal", type=_positive, help="start value of h_internal [s]")
    b.add_argument("--fmi", default="2", metavar="{2,3,2,3}",
                   help="FMI version(s): 2 (default), 3, or 2,3 for both (the FMI 3.0 FMU "
                        "then goes beside --out as <stem>_fmi3.fmu)")
    b.add_argument("--platforms", type=_platforms,
                   help=f"binaries to pack, comma-separated subset of {','.join(PLATFORMS3)} "
                        "(default: all; aarch64-darwin: FMI 3.0 only)")
    b.add_argument("--no-sources", action="store_true",
                   help="leave out sources/ (the source FMU)")
    b.set_defaults(func=cmd_build)

    i = sub.add_parser("info", help="print the variables (causality, unit, description)")
    i.add_argument("file", type=Path)
    i.add_argument("--causality", choices=("input", "output", "parameter", "local"),
                   help="only this causality")
    i.set_defaults(func=cmd_info)

    v = sub.add_parser("validate", help="fmpy.validate_fmu plus a short CS and ME run")
    v.add_argument("file", type=Path)
    v.add_argument("--stop-time", type=_positive, default=0.1, help="end of the runs [s]")
    v.add_argument("--step", type=_positive, default=1e-3, help="communication step [s]")
    v.set_defaults(func=cmd_validate)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="python -m")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(["fmu", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args))
    except (ValueError, OSError) as exc:
        print(f"python -m fmu: error: {exc}", file=sys.stderr)
        return 2
