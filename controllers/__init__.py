"""soacosim controllers: blocks with declared ports that the co-simulation master wires.

Each block satisfies `cosim.block.Block` by shape (name, input_ports, output_ports,
sample_time, parameters, reset, outputs, update) and works alone on numpy arrays.
"""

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
from .limits import TorqueLimit
from .pd import PDGravity
from .trajectory import (
    EllipseTrajectory,
    JointSines,
    QuinticWaypoints,
    Trajectory,
    TrajectoryError,
)

__all__ = [
    "THESIS_GAMMA",
    "AdaptiveCTC",
    "EllipseTrajectory",
    "InverseDynamicsInnerLoop",
    "JointSines",
    "PDGravity",
    "PDOuterLoop",
    "PayloadAdaptiveCTC",
    "Port",
    "QuinticWaypoints",
    "SlotineLi",
    "TorqueLimit",
    "Trajectory",
    "TrajectoryError",
    "lyapunov_P",
    "pseudo_inertia",
    "sampled_gain_limit",
    "sampled_update_radius",
    "slotine_li_regressor",
]
