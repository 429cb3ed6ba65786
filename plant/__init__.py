"""soacosim plant: SOA rigid-body dynamics of serial robots (C++17/Eigen core)."""

import sysconfig as _sysconfig
from pathlib import Path as _Path

# Run from a source checkout (the repository root first on sys.path, as `python -c ...` in
# a clone does), this folder lacks the compiled extension: the installed package's folder
# supplies it, searched after this one (the way fmu._package_dirs finds the built FMU).
_installed = _Path(_sysconfig.get_paths()["platlib"]) / __name__
if _installed.is_dir() and _installed.resolve() != _Path(__file__).resolve().parent:
    __path__.append(str(_installed))

from . import urdf as _urdf
from ._version import __version__ as __version__
from .robot import JointLimits, Payload, Robot, check_inertia
from .source import RobotSource
from .visuals import Visual, VisualModel

# The URDF facade of Robot. plant/urdf.py builds Robots, so plant/robot.py may not import it
# (not even inside a function: the two would import each other); the package, which imports
# both, joins them here, before any user of plant can see Robot.
Robot.from_urdf = classmethod(_urdf.from_urdf)
Robot.to_urdf = _urdf.write_urdf
read_urdf = _urdf.read_urdf

__all__ = ["JointLimits", "Payload", "Robot", "RobotSource", "Visual", "VisualModel",
           "check_inertia", "read_urdf"]
