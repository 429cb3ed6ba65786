"""soacosim controllers: blocks with declared ports that the co-simulation master wires.

Each block satisfies `cosim.core.protocol.Block` by shape (name, input_ports, output_ports,
sample_time, parameters, reset, outputs, update) and works alone on numpy arrays.
"""

import sysconfig as _sysconfig
from pathlib import Path as _Path

# Run from a source checkout (the repository root first on sys.path, as `python -c ...` in
# a clone does), this folder lacks the compiled extension: the installed package's folder
# supplies it, searched after this one (the way fmu._package_dirs finds the built FMU).
_installed = _Path(_sysconfig.get_paths()["platlib"]) / __name__
if _installed.is_dir() and _installed.resolve() != _Path(__file__).resolve().parent:
    __path__.append(str(_installed))

from plant._version import __version__ as __version__

from ._ports import Port
from .adaptive import (
    THESIS_GAMMA,
    AdaptiveCTC,
    PayloadAdaptiveCTC,
    SlotineLi,
    lyapunov_P,
    pseudo_inertia,
    sampled_gain_limit,
    sampled_update_radius,
    slotine_li_regressor,
)
from .ctc import InverseDynamicsInnerLoop, PDOuterLoop
from .drive import TorqueDrive
from .excitation import Excitation, optimise_excitation, regressor_condition
from .limits import TorqueLimit
from .pd import PDGravity
from .sensors import JointSensors, encoder_resolution
from .trajectory import (
    EllipseTrajectory,
    FourierTrajectory,
    JointSines,
    QuinticWaypoints,
    Trajectory,
    TrajectoryError,
)

__all__ = [
    "THESIS_GAMMA",
    "AdaptiveCTC",
    "EllipseTrajectory",
    "Excitation",
    "FourierTrajectory",
    "InverseDynamicsInnerLoop",
    "JointSensors",
    "JointSines",
    "PDGravity",
    "PDOuterLoop",
    "PayloadAdaptiveCTC",
    "Port",
    "QuinticWaypoints",
    "SlotineLi",
    "TorqueDrive",
    "TorqueLimit",
    "Trajectory",
    "TrajectoryError",
    "encoder_resolution",
    "lyapunov_P",
    "optimise_excitation",
    "pseudo_inertia",
    "regressor_condition",
    "sampled_gain_limit",
    "sampled_update_radius",
    "slotine_li_regressor",
]
