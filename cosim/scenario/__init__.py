"""Scenario files (TOML) and the diagrams built from them, one module a step:

    schema.py            the fields, their defaults and checks; load, check
    trajectory_files.py  the excitation files a scenario may name
    robots.py            the robot and the true plant (mass errors, payload, friction)
    trajectory.py        the trajectory block, one maker per `[trajectory] type`
    controllers.py       the controller blocks, one factory per kind of controller
    build.py             build_diagram: the steps above, the plant FMU and one wiring
"""

from .build import build_diagram, fmu_parameters
from .robots import plant_robot, robot_of
from .schema import (
    SCENARIO_DIR,
    SCHEMA,
    USED_BY,
    Scenario,
    ScenarioError,
    check,
    load,
    recheck,
    shipped,
)
from .trajectory import make_trajectory

__all__ = ["SCENARIO_DIR", "SCHEMA", "USED_BY", "Scenario", "ScenarioError", "build_diagram",
           "check", "fmu_parameters", "load", "make_trajectory", "plant_robot", "recheck",
           "robot_of", "shipped"]
