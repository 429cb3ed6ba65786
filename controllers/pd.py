"""Independent-joint PD with gravity compensation: the linear baseline of chapter 4.

tau = K_p (q_d - q) + K_v (qd_d - qd) + g_hat(q). Each joint is a PD loop that ignores
the coupling and the configuration-dependent inertia the computed-torque law cancels,
so its tracking degrades with speed; it needs no acceleration feedforward.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from plant.robot import Robot

from ._ports import BlockBase, Port, finite
from .ctc import pd_gains


class PDGravity(BlockBase):
    """tau = K_p e + K_v e_dot + g_hat(q), e = q_d - q, gravity from the internal model."""

    def __init__(self, model: Robot, kp: Any, kv: Any, *, name: str = "pd") -> None:
        if not isinstance(model, Robot):
            raise ValueError(f"{name}: model must be a plant.Robot, got {type(model).__name__}")
        n = model.dof
        self.kp, self.kv = pd_gains(kp, kv, n, name)
        ins = (
            Port("q_d", n, (), "rad", "desired positions"),
            Port("qd_d", n, (), "rad/s", "desired velocities"),
            Port("q", n, (), "rad", "measured positions"),
            Port("qd", n, (), "rad/s", "measured velocities"),
        )
        outs = (Port("tau", n, ("q_d", "qd_d", "q", "qd"), "N m", "joint torques"),)
        self._init_block(name, ins, outs, 0.0, {"kp": self.kp.copy(), "kv": self.kv.copy(),
                                                "model": model.name})
        self.model = model
        self.dof = n
        self._tau = self._out["tau"]
        self._psi = np.empty(2 * n)
        self._e, self._ed = self._psi[:n], self._psi[n:]
        self._K = np.hstack([np.diag(self.kp), np.diag(self.kv)])
        self._g = np.empty(n)
        self._grav = model.gravity_torques

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        tau = self._tau
        try:
            self._check_shapes(inputs)
            self._grav(inputs["q"], self._g)
            np.subtract(inputs["q_d"], inputs["q"], out=self._e)
            np.subtract(inputs["qd_d"], inputs["qd"], out=self._ed)
            np.dot(self._K, self._psi, out=tau)
            tau += self._g
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        if self.validate_inputs and not finite(tau):
            self._fail(inputs)
        return self._out
