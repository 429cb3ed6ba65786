"""The desired trajectory of a scenario, the block named "traj": one maker per `[trajectory]
type` (joint sines, the flange ellipse, quintic waypoints, a Fourier series given or read
from an excitation file)."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from plant import Robot

from .robots import _robot_key, per_joint
from .schema import Scenario, ScenarioError, _where

# The preset ellipse of a robot (its 401 inverse-kinematics nodes, ~0.5 s), solved once per
# process: the runs of a study or sweep on one worker share it. Keyed by the robot's digest,
# so a hit gives the same floats as solving again.
_ELLIPSE_PRESETS: dict[str, Any] = {}


def _ellipse_preset(robot: Robot) -> Any:
    """`EllipseTrajectory.irb6620_default(robot)`, solved once per process and robot; each
    call gets its own copy (a block's output arrays are its own) sharing only `robot`."""
    import controllers as ctl

    key = _robot_key(robot)
    base = _ELLIPSE_PRESETS.get(key)
    if base is None:
        base = _ELLIPSE_PRESETS[key] = ctl.EllipseTrajectory.irb6620_default(robot)
    return copy.deepcopy(base, {id(base._robot): robot})


def _sines(t: dict[str, Any], robot: Robot, sc: Scenario, where: str) -> Any:
    import controllers as ctl

    base = ctl.JointSines.irb6620_default() if t["preset"] == "irb6620" else None
    fields = {}
    for key in ("amplitude", "frequency_hz", "phase", "offset"):
        if t[key] is not None:
            fields[key] = per_joint(t[key], robot.dof, f"[trajectory].{key}", where)
        elif base is not None:
            fields[key] = np.asarray(base.parameters[key], dtype=float)
        elif key in ("amplitude", "frequency_hz"):
            raise ScenarioError(f"{where}: [trajectory].{key} is required with preset = "
                                "'none'")
    return ctl.JointSines(name="traj", **fields)


def _ellipse(t: dict[str, Any], robot: Robot, sc: Scenario, where: str) -> Any:
    import controllers as ctl

    fields = ("centre", "semi_axes", "period")
    if t["preset"] == "none":
        missing = [k for k in fields + ("normal",) if t[k] is None]
        if missing:
            raise ScenarioError(f"{where}: [trajectory].{missing[0]} is required with "
                                "preset = 'none'")
        return ctl.EllipseTrajectory(robot, t["centre"], t["semi_axes"], t["period"],
                                     normal=t["normal"], name="traj")
    base = _ellipse_preset(robot)
    if all(t[k] is None for k in fields + ("normal",)):
        return base
    # Fields not given come from the preset, with its IK seed and tool orientation.
    p = base.parameters
    kwargs: dict[str, Any] = {k: (t[k] if t[k] is not None else p[k]) for k in fields}
    if t["normal"] is not None:
        kwargs["normal"] = t["normal"]
    else:
        kwargs["axes"] = (p["u"], p["v"])
    return ctl.EllipseTrajectory(robot, kwargs.pop("centre"), kwargs.pop("semi_axes"),
                                 kwargs.pop("period"), orientation=p["orientation"],
                                 q_seed=p["q_seed"], name="traj", **kwargs)


def _fourier(t: dict[str, Any], robot: Robot, sc: Scenario, where: str) -> Any:
    """A Fourier series: its coefficients in the scenario (`fourier`) or in a file that
    `soacosim excitation` wrote (`excitation`)."""
    import controllers as ctl

    try:
        if t["type"] == "fourier":
            q0 = 0.0 if t["q0"] is None else t["q0"]
            return ctl.FourierTrajectory(t["a"], t["b"], t["omega_f"], q0, name="traj")
        from .trajectory_files import load_trajectory, resolve

        return load_trajectory(resolve(t["file"], sc.path), robot.dof, name="traj")
    except ValueError as exc:
        raise ScenarioError(f"{where}: [trajectory]: {exc}") from None


def _quintic(t: dict[str, Any], robot: Robot, sc: Scenario, where: str) -> Any:
    import controllers as ctl

    if t["times"] is None or t["waypoints"] is None:
        raise ScenarioError(f"{where}: [trajectory] type 'quintic' needs times and waypoints")
    return ctl.QuinticWaypoints(t["times"], t["waypoints"], name="traj")


# [trajectory] type -> the maker of its block (same arguments for every type).
TRAJECTORIES = {"sines": _sines, "ellipse": _ellipse, "fourier": _fourier,
                "excitation": _fourier, "quintic": _quintic}


def make_trajectory(sc: Scenario, robot: Robot) -> Any:
    """The trajectory block ("traj") of `[trajectory]` for `robot`."""
    t = sc["trajectory"]
    return TRAJECTORIES[t["type"]](t, robot, sc, _where(sc.path))
