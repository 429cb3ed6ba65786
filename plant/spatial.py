"""Rotations and rigid-body shifts shared by the model, the inertia tools and the URDF
reader: the bottom of plant's import graph (numpy only), so that none of those modules has
to import another for a three-line formula.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def rotation_rpy(rpy: Any) -> np.ndarray:
    """URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rpy_from_rotation(R: np.ndarray) -> np.ndarray:
    """Inverse of rotation_rpy (pitch in [-pi/2, pi/2]). Roll comes from what is left of R
    once pitch and yaw are taken out, so it stays exact near gimbal lock (pitch = +-90 deg),
    where R's entries that would give roll and yaw directly are rounding noise."""
    pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    yaw = np.arctan2(R[1, 0], R[0, 0])  # noisy near lock, which roll then absorbs
    rest = rotation_rpy((0.0, pitch, yaw)).T @ R  # = Rx(roll)
    return np.array([np.arctan2(rest[2, 1], rest[1, 1]), pitch, yaw])


def parallel_axis(mass: float, d: np.ndarray) -> np.ndarray:
    """What moving the reference point of an inertia by `d` away from the CoM adds to it:
    m (|d|^2 1 - d d^T) (the parallel-axis theorem, Steiner)."""
    return mass * (d @ d * np.eye(3) - np.outer(d, d))
