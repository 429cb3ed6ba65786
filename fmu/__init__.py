"""soacosim fmu: the SOA robot as an FMI 2.0 and 3.0 co-simulation and model-exchange FMU.

One generic binary (C++ SOA core + a thin FMI layer) serves every robot; `build`
packs it with a modelDescription.xml and a resource file generated from a
`plant.Robot`. `default_fmu()` is the IRB 6620 FMU built at install time.

    import fmu
    path = fmu.default_fmu()                       # IRB6620.fmu shipped with the package
    path3 = fmu.default_fmu(fmi=3)                 # its FMI 3.0 twin, IRB6620_fmi3.fmu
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
from .description3 import LIBRARY_SUFFIXES, PLATFORM_TUPLES, write_fmu3
from .variables import GROUPS, MAX_DOF, VR_BLOCK, expand

if TYPE_CHECKING:
    from plant import Robot

__all__ = ["GROUPS", "MAX_DOF", "PLATFORMS", "PLATFORMS3", "VR_BLOCK", "binary_path", "build",
           "default_fmu", "expand", "fingerprint", "match_robot", "read_fingerprint",
           "robot_fingerprint", "sources_path", "spec_from_robot"]

# FMI 2.0 platforms every FMU carries by default (binaries cross-built at install time);
# FMI 3.0 FMUs also carry aarch64-darwin.
PLATFORMS = tuple(PLATFORM_SUFFIX)
PLATFORMS3 = tuple(PLATFORM_TUPLES)

DEFAULT_FMU_NAME = "IRB6620.fmu"
DEFAULT_FMU_NAMES = {2: DEFAULT_FMU_NAME, 3: "IRB6620_fmi3.fmu"}
FMI_VERSIONS = (2, 3)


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


def _check_fmi(fmi: int) -> int:
    if fmi not in FMI_VERSIONS:
        raise ValueError(f"fmi must be one of {FMI_VERSIONS}, got {fmi!r}")
    return fmi


def binary_path(platform: str = "linux64", fmi: int = 2) -> Path:
    """The generic FMU library for a platform (linux64, win64, darwin64; FMI 3.0 also
    aarch64-darwin) and FMI version, installed with the package."""
    known = PLATFORMS3 if _check_fmi(fmi) == 3 else PLATFORMS
    if platform not in known:
        raise ValueError(f"unknown platform {platform!r} for FMI {fmi}.0 "
                         f"(known: {', '.join(known)})")
    if fmi == 3:
        tup = PLATFORM_TUPLES[platform]
        return _find(f"binaries3/{tup}/{MODEL_IDENTIFIER}{LIBRARY_SUFFIXES[tup]}",
                     f"the {platform} FMI 3.0 FMU binary")
    return _find(f"binaries/{platform}/{MODEL_IDENTIFIER}{PLATFORM_SUFFIX[platform]}",
                 f"the {platform} FMU binary")


def sources_path() -> Path:
    """sources.zip: the source FMU's sources/ (our C++, FMI headers, Eigen headers)."""
    return _find("sources.zip", "the FMU sources")


def default_fmu(fmi: int = 2) -> Path:
    """The ABB IRB 6620 FMU (FMI 2.0, or 3.0 with fmi=3) built at install time."""
    return _find(DEFAULT_FMU_NAMES[_check_fmi(fmi)], f"the IRB 6620 FMU (FMI {fmi}.0)")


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
          sources: bool = True, fmi: int = 2) -> Path:
    """Write an FMU of `robot` to `path` (start values of q0, qd0, h_internal optional),
    FMI 2.0 or (fmi=3) FMI 3.0.

    `platforms`: the binaries to pack (default all of `PLATFORMS`, FMI 3.0 all of
    `PLATFORMS3`; an empty list gives a source-only FMU); `sources`: pack sources/ (a
    source FMU)."""
    known = PLATFORMS3 if _check_fmi(fmi) == 3 else PLATFORMS
    chosen = list(known if platforms is None else platforms)
    bad = [p for p in chosen if p not in known]
    if bad:
        raise ValueError(f"unknown platform(s) {', '.join(map(repr, bad))} for FMI {fmi}.0 "
                         f"(known: {', '.join(known)})")
    if not chosen and not sources:
        raise ValueError("an FMU needs binaries (platforms) or sources")
    spec = spec_from_robot(robot, q0=q0, qd0=qd0, h_internal=h_internal)
    src = sources_path() if sources else None
    if fmi == 3:
        return write_fmu3(spec, {PLATFORM_TUPLES[p]: binary_path(p, 3) for p in chosen}, path,
                          sources=src)
    return write_fmu(spec, {p: binary_path(p) for p in chosen}, path, sources=src)


def match_robot(path: str | os.PathLike[str], robot: Robot) -> str:
    """Check that the FMU at `path` was built for `robot`: a scenario run on an FMU of
    another robot would simulate the wrong arm without any error.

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


def __getattr__(name: str) -> Any:
    """`fmu.__version__`, read on first use: importing plant (for its version record) at
    import time would load the compiled core, which the FMU generator at build time lacks."""
    if name == "__version__":
        from plant._version import __version__

        return __version__
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
