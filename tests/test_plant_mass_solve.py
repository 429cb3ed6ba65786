"""Robot.mass_solve: M_hat(q)^-1 b by the articulated-body recursion, against a dense
solve with the mass matrix of the model whose masses are scaled explicitly."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from plant import Robot

_spec = importlib.util.spec_from_file_location(
    "plant_chains", Path(__file__).parent / "data" / "plant_chains.py")
chains = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(chains)


def _scaled(robot: Robot, s: np.ndarray) -> Robot:
    """The model with link i's mass and inertia times s[i], payload times s[n]."""
    r = robot.with_masses(robot.masses * s[: robot.dof])
    if robot.payload.mass > 0:
        p = robot.payload
        r = r.with_payload(p.mass * s[-1], p.com, p.inertia * s[-1])
    return r


@pytest.mark.parametrize("which", ["irb6620", "irb6620_payload_armature", "chain7"])
def test_mass_solve_equals_dense_solve(which):
    rng = np.random.default_rng(7)
    if which == "chain7":
        robot = chains.random_chain(7, seed=3, prismatic=(3,), payload=True)
    else:
        robot = Robot.irb6620()
        if which != "irb6620":
            robot = robot.with_payload(40.0, [0.0, 0.05, 0.12], np.diag([0.4, 0.5, 0.3]))
            robot = robot._replace(armature=np.linspace(0.5, 3.0, 6))
    c = len(robot.mass_parameters)
    for _ in range(25):
        q = rng.uniform(-1.5, 1.5, robot.dof)
        b = rng.normal(size=robot.dof) * 100.0
        s = rng.uniform(0.2, 4.0, c)
        y = robot.mass_solve(q, b, s)
        M = _scaled(robot, s).mass_matrix(q)
        np.testing.assert_allclose(M @ y, b, rtol=1e-11, atol=1e-11 * np.abs(b).max())
        np.testing.assert_allclose(robot.mass_solve(q, b), np.linalg.solve(
            robot.mass_matrix(q), b), rtol=1e-10, atol=1e-12)


def test_mass_solve_rejects_bad_scale():
    r = Robot.irb6620()
    with pytest.raises(ValueError, match=r"mass_scale\[2\] must be > 0"):
        r.mass_solve(np.zeros(6), np.ones(6), [1, 1, 0.0, 1, 1, 1])
    with pytest.raises(ValueError, match=r"mass_scale must have shape \(6,\)"):
        r.mass_solve(np.zeros(6), np.ones(6), np.ones(7))
    with pytest.raises(ValueError, match=r"b\[1\] is not finite"):
        r.mass_solve(np.zeros(6), [1.0, np.nan, 0, 0, 0, 0])
