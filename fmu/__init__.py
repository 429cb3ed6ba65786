"""soacosim fmu: the SOA robot as an FMI 2.0 co-simulation and model-exchange FMU.

One generic binary (C++ SOA core + a thin FMI layer) serves every robot; `build`
packs it with a modelDescription.xml and a resource file generated from a
`plant.Robot`. `default_fmu()` is the IRB 6620 FMU built at install time.

    import fmu
    path = fmu.default_fmu()                       # IRB6620.fmu shipped with the package
    fmu.build(Robot.from_urdf("arm.urdf"), "arm.fmu")

This module imports only the standard library at import time (CMake runs the
generator in an environment where `plant` is not importable).
"""

from __future__ import annotations

import os
import sysconfig
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .description import (
    MODEL_IDENTIFIER,
    PLATFORM_SUFFIX,
    fingerprint,
    read_fingerprint,
    write_fmu,
)
from .variables import GROUPS, MAX_DOF, VR_BLOCK, expand

if TYPE_CHECKING:
    from plant import Robot

__all__ = ["GROUPS", "MAX_DOF", "PLATFORMS", "VR_BLOCK", "binary_path", "build", "default_fmu",
           "expand", "fingerprint", "match_robot", "read_fingerprint", "robot_fingerprint",
           "sources_path",
           "spec_from_robot"]

# FMI 2.0 platforms every FMU carries by default (binaries cross-built at install time).
PLATFORMS = tuple(PLATFORM_SUFFIX)

DEFAULT_FMU_NAME = "IRB6620.fmu"


def _package_dirs() -> list[Path]:
    """Where installed package data may sit: the package directory, and (editable
    installs) the site-packages directory CMake installed into."""
    dirs = [Path(p) for p in __path__]
    for key in ("platlib", "purelib"):
        dirs.append(Path(sysconfig.get_paths()[key]) / "fmu")
    out: list[Path] = []
    for d in dirs:
        if d not in out:
            out.append(d)
    return out


def _find(relative: str, what: str) -> Path:
    env = os.environ.get("SOACOSIM_FMU_DIR")
    dirs = ([Path(env)] if env else []) + _package_dirs()
    for d in dirs:
        p = d / relative
        if p.is_file():
            return p
    raise FileNotFoundError(
        f"{what} ({relative}) not found in {[str(d) for d in dirs]}: is soacosim installed "
        "(pip install .)?"
    )


def binary_path(platform: str = "linux64") -> Path:
    """The generic FMU library for an FMI 2.0 platform (linux64, win64, darwin64),
    installed with the package."""
    if platform not in PLATFORM_SUFFIX:
        raise ValueError(f"unknown platform {platform!r} (known: {', '.join(PLATFORMS)})")
    return _find(f"binaries/{platform}/{MODEL_IDENTIFIER}{PLATFORM_SUFFIX[platform]}",
                 f"the {platform} FMU binary")


def sources_path() -> Path:
    """sources.zip: the source FMU's sources/ (our C++, FMI headers, Eigen headers)."""
    return _find("sources.zip", "the FMU sources")


def default_fmu() -> Path:
    """The ABB IRB 6620 FMU built at install time."""
    return _find(DEFAULT_FMU_NAME, "the IRB 6620 FMU")


def spec_from_robot(robot: Robot, *, q0: Any = None, qd0: Any = None,
                    h_internal: float | None = None) -> dict[str, Any]:
    """The generator's input for a `plant.Robot` (see fmu.description)."""
    spec: dict[str, Any] = {
        "name": robot.name,
        "joint_types": robot.joint_types,
        "joint_names": robot.joint_names,
        "link_names": robot.link_names,
        "description": robot.description(),
        "position_limits": robot.joint_limits.position.tolist(),
        "velocity_limits": robot.joint_limits.velocity.tolist(),
        "torque_limits": robot.joint_limits.torque.tolist(),
        "provenance": dict(getattr(robot, "provenance", {}) or {}),
    }
    if robot.loaded:  # a URDF's file, tip and locks, for `fmu info`
        spec["source"] = {k: robot.loaded[k] for k in ("urdf", "base", "tip", "lock")}
    if q0 is not None:
        spec["q0"] = list(map(float, q0))
    if qd0 is not None:
        spec["qd0"] = list(map(float, qd0))
    if h_internal is not None:
        spec["h_internal"] = float(h_internal)
    return spec


def build(robot: Robot, path: str | os.PathLike[str], *, q0: Any = None, qd0: Any = None,
          h_internal: float | None = None, platforms: Any = None,
          sources: bool = True) -> Path:
    """Write an FMU of `robot` to `path` (start values of q0, qd0, h_internal optional).

    `platforms`: the FMI 2.0 binaries to pack (default all of `PLATFORMS`; an empty list
    gives a source-only FMU); `sources`: pack sources/ (a source FMU)."""
    chosen = list(PLATFORMS if platforms is None else platforms)
    bad = [p for p in chosen if p not in PLATFORM_SUFFIX]
    if bad:
        raise ValueError(f"unknown platform(s) {', '.join(map(repr, bad))} "
                         f"(known: {', '.join(PLATFORMS)})")
    if not chosen and not sources:
        raise ValueError("an FMU needs binaries (platforms) or sources")
    spec = spec_from_robot(robot, q0=q0, qd0=qd0, h_internal=h_internal)
    return write_fmu(spec, {p: binary_path(p) for p in chosen}, path,
                     sources=sources_path() if sources else None)


def match_robot(path: str | os.PathLike[str], robot: Robot) -> str:
    """Check that the FMU at `path` was built for `robot` (issue 9: mismatched files).

    Another dof or another geometry (joint frames, axes, flange: fixed in the FMU) raises
    ValueError naming the FMU and both robots. Other masses, inertias, friction, payload
    or gravity are parameters the caller sets: returns a note saying so ("" when equal).
    An FMU without a fingerprint (not built by soacosim) is checked for its dof only."""
    from .description import read_fingerprint

    name = os.fspath(path)
    mine = robot_fingerprint(robot)
    theirs = read_fingerprint(path)
    if theirs is None:
        from fmpy import read_model_description
        md = read_model_description(name)
        dof = sum(1 for v in md.modelVariables
                  if v.causality == "input" and v.name.startswith("tau["))
        theirs = {"name": md.modelName, "dof": dof}
    if theirs["dof"] != mine["dof"]:
        raise ValueError(f"the FMU {name} has {theirs['dof']} joints ({theirs['name']}), "
                         f"the scenario's robot {mine['name']} has {mine['dof']}")
    if "geometry" not in theirs:
        return ""
    if theirs["geometry"] != mine["geometry"]:
        raise ValueError(f"the FMU {name} was built from robot {theirs['name']} (fingerprint "
                         f"{theirs['robot']}, geometry {theirs['geometry']}), not from the "
                         f"scenario's robot {mine['name']} (fingerprint {mine['robot']}, "
                         f"geometry {mine['geometry']}): rebuild it with soacosim fmu build")
    if theirs["parameters"] != mine["parameters"]:
        return (f"the FMU {name} was built from robot {theirs['name']} with parameters "
                f"{theirs['parameters']}; the scenario's robot {mine['name']} has parameters "
                f"{mine['parameters']} (same geometry): set through the FMU's parameters")
    return ""


def robot_fingerprint(robot: Robot) -> dict[str, Any]:
    """The fingerprint an FMU built from `robot` carries (see fmu.description.fingerprint)."""
    return fingerprint(spec_from_robot(robot))
