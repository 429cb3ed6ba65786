"""Scenario files (TOML): their schema and checks (schema.py), the trajectory files they may
name (trajectory_files.py), and the diagram built from a checked scenario (build.py)."""

from .build import build_diagram, fmu_parameters, make_trajectory, plant_robot, robot_of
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

__all__ = ["SCENARIO_DIR", "SCHEMA", "USED_BY", "Scenario", "ScenarioError", "build_diagram",
           "check", "fmu_parameters", "load", "make_trajectory", "plant_robot", "recheck",
           "robot_of", "shipped"]
