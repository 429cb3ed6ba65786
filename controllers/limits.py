"""Per-joint torque saturation (thesis Fig. 6.14, limits of Table 6.2)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from plant.robot import Robot

from ._ports import BlockBase, Port, as_vector, finite


class TorqueLimit(BlockBase):
    """tau = clip(tau_in, -limit, limit); saturated = 1.0 where |tau_in| > limit, else 0.0.

    A limit of inf leaves that joint free.
    """

    def __init__(self, limits: Any, *, name: str = "limit") -> None:
        lim = as_vector(limits, None, f"{name}: limits", allow_inf=True)
        bad = np.flatnonzero(~(lim > 0.0))
        if bad.size:
            raise ValueError(f"{name}: limits[{bad[0]}] = {lim[bad[0]]} must be > 0")
        n = lim.size
        ins = (Port("tau_in", n, (), "N m", "commanded torques"),)
        outs = (
            Port("tau", n, ("tau_in",), "N m", "saturated torques"),
            Port("saturated", n, ("tau_in",), "", "1.0 where the joint saturates, else 0.0"),
        )
        self._init_block(name, ins, outs, 0.0, {"limits": lim.copy()})
        self.limits = lim
        self._neg = -lim
        self.dof = n
        self._tau, self._sat = self._out["tau"], self._out["saturated"]
        self._abs = np.empty(n)

    @classmethod
    def for_robot(cls, robot: Robot, *, name: str = "limit") -> TorqueLimit:
        """The robot's maximum permissible joint torques (IRB 6620: Table 6.2)."""
        return cls(robot.joint_limits.torque, name=name)

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        try:
            self._check_shapes(inputs)
            x = inputs["tau_in"]
            np.minimum(x, self.limits, out=self._tau)  # np.clip costs 3x more here
            np.maximum(self._tau, self._neg, out=self._tau)
            np.not_equal(self._tau, x, out=self._sat)  # 1.0 exactly where clipped
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        if self.validate_inputs and not finite(self._tau):
            self._fail(inputs)
        return self._out
