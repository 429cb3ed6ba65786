"""One classical RK4 step of a robot's forward dynamics with the torque held, as the plant
FMU integrates each communication step (the tests' independent closed loops)."""

from __future__ import annotations

from typing import Any

import numpy as np


def rk4_step(robot: Any, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, h: float,
             a1: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(q, qd) after h seconds; `a1`, the acceleration at (q, qd), if already computed."""
    if a1 is None:
        a1 = robot.forward_dynamics(q, qd, tau)
    v2 = qd + h / 2 * a1
    a2 = robot.forward_dynamics(q + h / 2 * qd, v2, tau)
    v3 = qd + h / 2 * a2
    a3 = robot.forward_dynamics(q + h / 2 * v2, v3, tau)
    v4 = qd + h * a3
    a4 = robot.forward_dynamics(q + h * v3, v4, tau)
    return (q + h / 6 * (qd + 2 * v2 + 2 * v3 + v4),
            qd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4))
