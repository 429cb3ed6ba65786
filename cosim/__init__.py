"""soacosim cosim: the block protocol, diagrams, the fixed-step master, scenarios, CLI."""

from .block import Block, Port
from .blocks import Constant, UnitDelay
from .diagram import Diagram, DiagramError
from .master import Master, SimulationError, SimulationInterrupted, simulate
from .result import Result

__all__ = ["Block", "Constant", "Diagram", "DiagramError", "Master", "Port", "Result",
           "SimulationError", "SimulationInterrupted", "UnitDelay", "simulate"]
