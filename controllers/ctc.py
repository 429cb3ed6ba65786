"""Computed-torque control as two blocks (thesis Fig. 4.1).

Outer loop (eq. 4.13): u = qdd_d + K_v e_dot + K_p e, e = q_d - q (eq. 4.3).
Inner loop (eq. 4.11 with eq. 4.13): tau = M_hat(q) u + C_hat(q, qd), evaluated as one
inverse-dynamics call of the controller's internal model, which is the same thing in
O(n) and never forms M_hat. With an exact model the error obeys
e'' + K_v e' + K_p e = 0 (eq. 4.14); gains from (omega_n, zeta) by eq. 4.21.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from plant.robot import Robot

from ._ports import BlockBase, Port, as_vector, finite, tracking_inputs


def pd_gains(kp: Any, kv: Any, dof: int | None, who: str,
             names: tuple[str, str] = ("kp", "kv")) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint (kp, kv) vectors from scalars or vectors; both must be > 0 (eq. 4.19)."""
    n = dof
    for v in (kp, kv):
        if n is None and np.ndim(v) == 1:
            n = len(v)
    if n is None:
        raise ValueError(f"{who}: {names[0]} and {names[1]} are scalars: give dof")
    kp_v = as_vector(kp, n, f"{who}: {names[0]}")
    kv_v = as_vector(kv, n, f"{who}: {names[1]}")
    for what, arr in ((names[0], kp_v), (names[1], kv_v)):
        bad = np.flatnonzero(arr <= 0.0)
        if bad.size:
            raise ValueError(
                f"{who}: {what}[{bad[0]}] = {arr[bad[0]]} must be > 0 (eq. 4.19: the error "
                f"dynamics are stable only for positive gains)"
            )
    return kp_v, kv_v


class PDOuterLoop(BlockBase):
    """u = qdd_d + K_v (qd_d - qd) + K_p (q_d - q) (eq. 4.13), diagonal gains."""

    def __init__(self, kp: Any, kv: Any, *, dof: int | None = None, name: str = "outer") -> None:
        self.kp, self.kv = pd_gains(kp, kv, dof, name)
        n = self.kp.size
        ins = tracking_inputs(n)
        outs = (Port("u", n, ("q_d", "qd_d", "qdd_d", "q", "qd"), "rad/s^2",
                     "commanded acceleration of the linearised plant"),)
        self._init_block(name, ins, outs, 0.0, {"kp": self.kp.copy(), "kv": self.kv.copy()})
        self.dof = n
        self._u = self._out["u"]
        # psi = [e; e_dot]; u = [K_p K_v] psi + qdd_d in one product
        self._psi = np.empty(2 * n)
        self._e, self._ed = self._psi[:n], self._psi[n:]
        self._K = np.hstack([np.diag(self.kp), np.diag(self.kv)])

    @classmethod
    def from_bandwidth(cls, omega_n: Any, zeta: Any, dof: int, *,
                       name: str = "outer") -> PDOuterLoop:
        """k_p = omega_n^2, k_v = 2 zeta omega_n (eq. 4.21); zeta = 1 is critical damping."""
        w = as_vector(omega_n, dof, f"{name}: omega_n")
        z = as_vector(zeta, dof, f"{name}: zeta")
        if np.any(w <= 0.0) or np.any(z <= 0.0):
            raise ValueError(f"{name}: omega_n and zeta must be > 0, got {w.tolist()}, "
                             f"{z.tolist()}")
        return cls(w * w, 2.0 * z * w, name=name)

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        u = self._u
        try:
            self._check_shapes(inputs)
            np.subtract(inputs["q_d"], inputs["q"], out=self._e)     # eq. 4.3
            np.subtract(inputs["qd_d"], inputs["qd"], out=self._ed)  # eq. 4.4
            np.dot(self._K, self._psi, out=u)
            u += inputs["qdd_d"]                                     # eq. 4.13
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        if self.validate_inputs and not finite(u):
            self._fail(inputs)
        return self._out


class InverseDynamicsInnerLoop(BlockBase):
    """tau = M_hat(q) u + C_hat(q, qd) (eq. 4.11/4.13) with an internal model.

    `model` is the controller's belief about the robot, e.g. `Robot.irb6620().scaled(1.5)`
    for the thesis's "masses presumed 1.5 times heavier" (§6.6.2). C_hat includes the
    model's gravity, friction and armature.
    """

    def __init__(self, model: Robot, *, name: str = "inner") -> None:
        if not isinstance(model, Robot):
            raise ValueError(f"{name}: model must be a plant.Robot, got {type(model).__name__}")
        n = model.dof
        ins = (
            Port("u", n, (), "rad/s^2", "commanded acceleration"),
            Port("q", n, (), "rad", "measured positions"),
            Port("qd", n, (), "rad/s", "measured velocities"),
        )
        outs = (Port("tau", n, ("u", "q", "qd"), "N m", "joint torques"),)
        self._init_block(name, ins, outs, 0.0, {"model": model.name,
                                                "model_masses": model.masses})
        self.model = model
        self.dof = n
        self._tau = self._out["tau"]
        self._id = model.inverse_dynamics

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        try:
            self._check_shapes(inputs)
            # One O(n) core call: ID(q, qd, u) = M(q) u + C(q, qd).
            self._id(inputs["q"], inputs["qd"], inputs["u"], None, self._tau)
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        return self._out
