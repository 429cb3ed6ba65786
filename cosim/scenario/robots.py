"""The robots of a scenario: the robot the controller is designed for (the IRB 6620 or a URDF
robot), the true plant (its mass errors, payload and friction), and the helpers the other
building steps share: per-joint values and a robot's digest."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from plant import Robot

from .schema import Scenario, ScenarioError, _where


def robot_of(sc: Scenario) -> Robot:
    """The scenario's robot: the shipped IRB 6620, or `[plant] urdf` (or `[robot] urdf`)
    read with `[plant] tip`, `lock` and `estimate_inertia`."""
    r, p = sc["robot"], sc["plant"]
    if r["model"] == "irb6620" and not p["urdf"]:
        return Robot.irb6620()
    where = _where(sc.path)
    if p["urdf"] and r["urdf"] and p["urdf"] != r["urdf"]:
        raise ScenarioError(f"{where}: [plant].urdf and [robot].urdf name different files; "
                            "give one")
    urdf = Path(p["urdf"] or r["urdf"])
    if not urdf.is_absolute() and sc.path is not None:
        urdf = sc.path.parent / urdf
    for key in ("lock", "estimate_inertia"):
        if not isinstance(p[key], dict):
            raise ScenarioError(f"{where}: [plant].{key} must be a table, e.g. "
                                + ("{ joint = 0.5 }" if key == "lock" else
                                   "{ total_mass = 20.0 }") + f", got {p[key]!r}")
    try:
        return Robot.from_urdf(urdf, tip=p["tip"] or None, lock=p["lock"],
                               estimate_inertia=p["estimate_inertia"] or None)
    except ValueError as exc:
        raise ScenarioError(f"{where}: [plant].urdf: {exc}") from None


def per_joint(value: Any, n: int, field: str, where: str) -> np.ndarray:
    """A scalar or a list of `n` numbers as an array of `n`; another length names `field`."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 or arr.shape == (1,):
        return np.full(n, float(arr.reshape(-1)[0]))
    if arr.shape != (n,):
        raise ScenarioError(f"{where}: {field} needs 1 or {n} values, got {arr.size}")
    return arr


def plant_robot(sc: Scenario, robot: Robot) -> Robot:
    """The true plant: the robot with the scenario's mass factor, payload and friction."""
    p = sc["plant"]
    where = _where(sc.path)
    plant = robot.scaled(p["mass_factor"]) if p["mass_factor"] != 1.0 else robot
    link_factor = per_joint(p["link_mass_factor"], robot.dof, "[plant].link_mass_factor", where)
    if np.any(link_factor != 1.0):  # per-link mass errors (each inertia scales with its mass)
        plant = plant.with_masses(plant.masses * link_factor)
    if p["payload_mass"] > 0:
        inertia = None
        if p["payload_inertia"] is not None:  # principal moments about the CoM, flange axes
            inertia = np.diag(per_joint(p["payload_inertia"], 3, "[plant].payload_inertia",
                                        where))
        plant = plant.with_payload(p["payload_mass"], p["payload_com"], inertia)
    visc = per_joint(p["viscous"], robot.dof, "[plant].viscous", where)
    coul = per_joint(p["coulomb"], robot.dof, "[plant].coulomb", where)
    if np.any(visc) or np.any(coul):
        plant = plant._replace(viscous=visc, coulomb=coul)
    return plant


def _robot_key(robot: Robot) -> str:
    """A digest of everything that defines `robot` (geometry, inertial parameters, friction,
    payload, gravity, limits, names): the generator's input for its FMU. The per-process
    memos of the trajectory and controller steps are keyed by it."""
    import fmu as fmu_pkg

    text = json.dumps(fmu_pkg.spec_from_robot(robot), sort_keys=True,
                      default=lambda o: np.asarray(o).tolist())
    return hashlib.sha256(text.encode()).hexdigest()
