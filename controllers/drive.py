"""The joint drive's torque loop: the torque a controller asks for arrives through a lag.

A servo drive closes a current loop around each motor; seen from the controller, the joint
torque follows the command through that loop's bandwidth. `TorqueDrive` models it per joint
as a first-order lag 1/(1 + s/w) or a second-order w^2/(s^2 + 2 zeta w s + w^2), w = 2 pi f,
discretised exactly for a command held over each sample of T (zero-order hold):

    first order:  tau_{k+1} = a tau_k + (1 - a) u_k,  a = exp(-w T)   (step: 1 - a^(k))
    second order: x_{k+1} = Ad x_k + Bd u_k, tau_k = x_k[0],  [Ad Bd; 0 1] = expm([A B; 0 0] T)

Both are strictly proper, so the output depends on the state only (it breaks algebraic
loops; a torque command reaches the joint one sample later at the earliest).

The default bandwidth, 1 kHz: the current loops of industrial servo drives run at 8 to 16
kHz (current-controller cycles of 62.5 to 125 us) and close at bandwidths of about 1 to
3 kHz; 1 kHz is the conservative end. At a 1 kHz controller that is close to one sample of
delay; a drive with a torque sensor loop, or a slow one, is set by `bandwidth_hz`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.linalg

from ._ports import BlockBase, Port, as_vector, finite


def zoh_second_order(omega: float, zeta: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of w^2/(s^2 + 2 zeta w s + w^2), state (tau, tau_dot), held input over T:
    the matrix exponential of the augmented system (exact, no series truncation)."""
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0], aug[1, 1], aug[1, 2] = -omega * omega, -2.0 * zeta * omega, omega * omega
    E = scipy.linalg.expm(aug * T)
    return E[:2, :2].copy(), E[:2, 2].copy()


class TorqueDrive(BlockBase):
    """tau_cmd -> tau through each joint's torque loop (first or second order, exact ZOH).

    - `bandwidth_hz` f (scalar or per joint): the first order's corner frequency; the
      second order's natural frequency (its -3 dB bandwidth when `damping` is 1/sqrt 2).
    - `order`: 1 (default) or 2; `damping` zeta > 0 of the second order.
    - `sample_time` T (s): the drive's command period (the controller's, normally).
    - `tau0`: the torque at the start (the state after `reset`), default 0.
    """

    def __init__(self, dof: int, bandwidth_hz: Any = 1000.0, *, order: int = 1,
                 damping: float = 1.0 / math.sqrt(2.0), sample_time: float = 1e-3,
                 tau0: Any = 0.0, name: str = "drive") -> None:
        if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)) or dof < 1:
            raise ValueError(f"{name}: dof must be an integer >= 1, got {dof!r}")
        n = int(dof)
        if order not in (1, 2) or isinstance(order, bool):
            raise ValueError(f"{name}: order must be 1 or 2, got {order!r}")
        f = as_vector(bandwidth_hz, n, f"{name}: bandwidth_hz")
        bad = np.flatnonzero(~(f > 0.0))
        if bad.size:
            raise ValueError(f"{name}: bandwidth_hz[{bad[0]}] = {f[bad[0]]} must be > 0 Hz")
        zeta = float(damping)
        if order == 2 and not (math.isfinite(zeta) and zeta > 0.0):
            raise ValueError(f"{name}: damping must be > 0, got {damping}")
        T = float(sample_time)
        if not (math.isfinite(T) and T > 0.0):
            raise ValueError(f"{name}: the discretisation needs sample_time > 0, got "
                             f"{sample_time}")
        ins = (Port("tau_cmd", n, (), "N m", "commanded joint torques"),)
        outs = (Port("tau", n, (), "N m", "joint torques out of the drive"),)
        params: dict[str, Any] = {"bandwidth_hz": f.tolist(), "order": order}
        if order == 2:
            params["damping"] = zeta
        self._init_block(name, ins, outs, T, params)
        self.dof, self.order, self.bandwidth_hz, self.damping = n, order, f, zeta
        self.tau0 = as_vector(tau0, n, f"{name}: tau0")
        # Per joint, each new state component is a sum of elementwise products (no matrix
        # product: its summation order would depend on the BLAS, a native kernel's would not).
        # First order: tau' = a tau + b u; second order: row r of [Ad Bd] is c[r] below.
        if order == 1:
            self.a = np.exp(-2.0 * np.pi * f * T)
            self._b = -np.expm1(-2.0 * np.pi * f * T)  # 1 - a without the cancellation
        else:
            c = np.empty((2, 3, n))
            for j in range(n):
                Ad, Bd = zoh_second_order(2.0 * math.pi * f[j], zeta, T)
                c[:, :2, j], c[:, 2, j] = Ad, Bd
            self._c = c
        self._x = np.zeros((order, n))  # tau (then tau_dot)
        self._new = np.zeros((order, n))
        self._tmp = np.zeros(n)
        self._tau = self._out["tau"]
        self.reset(0.0)

    def reset(self, t0: float) -> None:
        self._x[:] = 0.0
        self._x[0] = self.tau0

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        np.copyto(self._tau, self._x[0])
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        try:
            self._check_shapes(inputs)
            u = inputs["tau_cmd"]
            if self.validate_inputs and not finite(u):
                self._fail(inputs)
            if self.order == 1:
                np.multiply(self.a, self._x[0], out=self._new[0])
                np.multiply(self._b, u, out=self._tmp)
                self._new[0] += self._tmp
            else:
                x, tmp = self._x, self._tmp
                for r in range(2):
                    c, new = self._c[r], self._new[r]
                    np.multiply(c[0], x[0], out=new)
                    np.multiply(c[1], x[1], out=tmp)
                    new += tmp
                    np.multiply(c[2], u, out=tmp)
                    new += tmp
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        np.copyto(self._x, self._new)
