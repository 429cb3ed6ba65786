"""Random serial chains for the plant tests (imported by tests/test_plant_*.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from plant import Payload, Robot


def random_inertia(rng: np.random.Generator, mass: float, size: float) -> np.ndarray:
    """A physically consistent inertia about the CoM: from the second moments of a mass
    distribution, so it is positive definite and meets the triangle inequality."""
    second = mass * rng.uniform(0.05, 1.0, 3) * size**2  # integral of x^2, y^2, z^2 dm
    principal = np.array([second[1] + second[2], second[0] + second[2], second[0] + second[1]])
    R = Rotation.random(random_state=rng).as_matrix()
    return R @ np.diag(principal) @ R.T


def random_chain(
    n: int,
    seed: int,
    prismatic: tuple[int, ...] = (),
    gravity: np.ndarray | None = None,
    payload: bool = False,
) -> Robot:
    """A random n-joint chain: random axes, offsets, joint-frame rotations, masses, CoMs and
    inertias, finite limits (so Pinocchio keeps one coordinate per revolute joint)."""
    rng = np.random.default_rng(seed)
    types = ["prismatic" if k in prismatic else "revolute" for k in range(n)]
    if gravity is None:
        gravity = 9.81 * Rotation.random(random_state=rng).apply([0.0, 0.0, -1.0])
    mass = rng.uniform(0.5, 8.0, n)
    pos = np.array([(-0.6, 0.8) if t == "prismatic" else (-3.0, 3.0) for t in types])
    pay = None
    if payload:
        pay = Payload(2.5, rng.uniform(-0.1, 0.1, 3), random_inertia(rng, 2.5, 0.08))
    return Robot(
        name=f"random{n}",
        link_names=[f"link{k + 1}" for k in range(n)],
        joint_names=[f"joint{k + 1}" for k in range(n)],
        joint_types=types,
        joint_origin=rng.uniform(-0.3, 0.3, (n, 3)),
        joint_rotation=Rotation.random(n, random_state=rng).as_matrix(),
        axis=rng.normal(size=(n, 3)),
        mass=mass,
        com=rng.uniform(-0.15, 0.15, (n, 3)),
        inertia=[random_inertia(rng, m, 0.1) for m in mass],
        tip_origin=rng.uniform(-0.1, 0.1, 3),
        tip_rotation=Rotation.random(random_state=rng).as_matrix(),
        gravity=gravity,
        payload=pay,
        position_limits=pos,
        velocity_limits=rng.uniform(1.0, 3.0, n),
        torque_limits=rng.uniform(50.0, 500.0, n),
    )


def random_state(robot: Robot, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """(q, qd, qdd, tau, f_tip) with q inside the position limits."""
    n = robot.dof
    lim = robot.joint_limits.position
    q = rng.uniform(lim[:, 0], lim[:, 1])
    return (q, rng.normal(size=n), rng.normal(size=n), 20.0 * rng.normal(size=n),
            np.concatenate([5.0 * rng.normal(size=3), 30.0 * rng.normal(size=3)]))


def write_models(tmp: Path) -> dict[str, tuple[Robot, Path]]:
    """The three acceptance models and their URDF files (via Robot.to_urdf)."""
    robots = {
        "irb6620": Robot.irb6620(),
        "random7_prismatic": random_chain(7, seed=7, prismatic=(3,)),
        "random24": random_chain(24, seed=24),
    }
    return {name: (r, r.to_urdf(tmp / f"{name}.urdf")) for name, r in robots.items()}
