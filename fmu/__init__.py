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

from .description import BINARY_NAME, write_fmu
from .description3 import write_fmu3
from .variables import GROUPS, MAX_DOF, VR_BLOCK, expand

if TYPE_CHECKING:
    from plant import Robot

__all__ = ["GROUPS", "MAX_DOF", "VR_BLOCK", "binary_path", "build", "default_fmu", "expand",
           "spec_from_robot"]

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


def binary_path(fmi: int = 2) -> Path:
    """The generic FMU shared library (FMI 2.0 or 3.0 layer) installed with the package."""
    if _check_fmi(fmi) == 3:
        return _find(f"binaries3/x86_64-linux/{BINARY_NAME}", "the FMI 3.0 FMU binary")
    return _find(f"binaries/linux64/{BINARY_NAME}", "the FMU binary")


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
    }
    if q0 is not None:
        spec["q0"] = list(map(float, q0))
    if qd0 is not None:
        spec["qd0"] = list(map(float, qd0))
    if h_internal is not None:
        spec["h_internal"] = float(h_internal)
    return spec


def build(robot: Robot, path: str | os.PathLike[str], *, q0: Any = None, qd0: Any = None,
          h_internal: float | None = None, fmi: int = 2) -> Path:
    """Write an FMU of `robot` to `path` (start values of q0, qd0, h_internal optional),
    FMI 2.0 or (fmi=3) FMI 3.0."""
    spec = spec_from_robot(robot, q0=q0, qd0=qd0, h_internal=h_internal)
    if _check_fmi(fmi) == 3:
        return write_fmu3(spec, {"x86_64-linux": binary_path(3)}, path)
    return write_fmu(spec, binary_path(), path)
