"""Desired trajectories: blocks with no inputs and outputs q_d, qd_d, qdd_d.

Every trajectory's three outputs are exact derivatives of one another (analytic
formulas or piecewise polynomials differentiated term by term), so a computed-torque
loop with an exact model tracks them with the error dynamics of eq. 4.14 and nothing
else. `check(robot, t_final)` validates a trajectory against the robot's joint ranges
and speed limits (thesis Table 6.2) before any simulation.
"""

from __future__ import annotations

import bisect
import hashlib
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from plant.robot import Robot

from ._ports import BlockBase, Port, as_vector


class TrajectoryError(ValueError):
    """A trajectory the robot cannot follow: names the joint, the time and the value."""


_TWO_PI = 2.0 * math.pi


# Keys of the checks that passed (Trajectory.check).
_CHECKED: set[str] = set()
# Times per piece of `sample` and of the limit check: bounded temporaries (an hour at 1 kHz
# is 3.6 M samples) at full vector speed.
SAMPLE_CHUNK = 16384


class Trajectory(BlockBase):
    """Base of the trajectory blocks: no inputs, outputs q_d, qd_d, qdd_d (no feedthrough)."""

    dof: int

    def _init_trajectory(self, dof: int, name: str, parameters: dict[str, Any]) -> None:
        outs = (
            Port("q_d", dof, (), "rad", "desired joint positions"),
            Port("qd_d", dof, (), "rad/s", "desired joint velocities"),
            Port("qdd_d", dof, (), "rad/s^2", "desired joint accelerations"),
        )
        self.dof = dof
        self._init_block(name, (), outs, 0.0, parameters)
        self._q, self._qd, self._qdd = self._out["q_d"], self._out["qd_d"], self._out["qdd_d"]

    def _eval(self, t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        raise NotImplementedError

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, qd_d, qdd_d) at t, as new arrays."""
        q, qd, qdd = np.empty(self.dof), np.empty(self.dof), np.empty(self.dof)
        self._eval(float(t), q, qd, qdd)
        return q, qd, qdd

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        self._eval(t, self._q, self._qd, self._qdd)
        return self._out

    def sample(self, times: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at each of `times`, shape (len(times), dof) each."""
        ts = np.asarray(times, dtype=float).reshape(-1)
        Q, QD, QDD = (np.empty((ts.size, self.dof)) for _ in range(3))
        for a in range(0, ts.size, SAMPLE_CHUNK):
            b = min(a + SAMPLE_CHUNK, ts.size)
            self._sample_into(ts[a:b], Q[a:b], QD[a:b], QDD[a:b])
        return Q, QD, QDD

    def _sample_into(self, ts: np.ndarray, Q: np.ndarray, QD: np.ndarray,
                     QDD: np.ndarray) -> None:
        """Rows of Q, QD, QDD at the times ts (at most SAMPLE_CHUNK): _eval per time, or
        the same arithmetic on all at once where a trajectory has it."""
        for i, t in enumerate(ts):
            self._eval(float(t), Q[i], QD[i], QDD[i])

    def check(self, robot: Robot, t_final: float, dt: float = 1e-3) -> None:
        """Raise TrajectoryError at the first sample (step dt over [0, t_final]) that
        leaves a joint range or exceeds a speed limit. A check that passed is remembered
        (per process, by the full content of the trajectory, the robot and the sampling), so
        a study's runs of one trajectory sample it once: 20 000 samples take longer than
        the native engine's whole 20 s run."""
        key = self._check_key(robot, t_final, dt)
        if key in _CHECKED:
            return
        self._check(robot, t_final, dt)
        if len(_CHECKED) >= 256:
            _CHECKED.clear()
        _CHECKED.add(key)

    def _check_key(self, robot: Robot, t_final: float, dt: float) -> str:
        h = hashlib.sha256(type(self).__qualname__.encode())
        lim = robot.joint_limits
        parts: list[tuple[str, Any]] = sorted(self.parameters.items())
        parts += sorted(robot.description().items())
        parts += [("limits", (lim.position, lim.velocity)), ("sampling", (t_final, dt))]
        for name, value in parts:
            h.update(name.encode())
            for v in value if isinstance(value, tuple) else (value,):
                arr = np.asarray(v)
                h.update(arr.tobytes() if arr.dtype != object else repr(v).encode())
                h.update(str(arr.shape).encode())
        return h.hexdigest()

    def _check(self, robot: Robot, t_final: float, dt: float) -> None:
        if robot.dof != self.dof:
            raise TrajectoryError(
                f"trajectory '{self.name}' has {self.dof} joints, robot '{robot.name}' has "
                f"{robot.dof}"
            )
        if not (math.isfinite(t_final) and t_final >= 0.0):
            raise TrajectoryError(f"t_final must be finite and >= 0, got {t_final}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise TrajectoryError(f"dt must be finite and > 0, got {dt}")
        ts = np.linspace(0.0, t_final, int(math.ceil(t_final / dt)) + 1)
        lim = robot.joint_limits
        names = robot.joint_names
        lo, hi, vmax = lim.position[:, 0], lim.position[:, 1], lim.velocity
        # Piece by piece (SAMPLE_CHUNK times): an hour's check holds one piece, not the
        # 3.6 M samples, and stops at the first piece that leaves a limit.
        Q, QD, QDD = (np.empty((min(SAMPLE_CHUNK, ts.size), self.dof)) for _ in range(3))
        for a in range(0, ts.size, SAMPLE_CHUNK):
            b = min(a + SAMPLE_CHUNK, ts.size)
            q, qd = Q[: b - a], QD[: b - a]
            self._sample_into(ts[a:b], q, qd, QDD[: b - a])
            viol = [
                (q < lo - 1e-12, q, "position", "rad",
                 lambda j: f"below the lower limit {lo[j]:.6g}"),
                (q > hi + 1e-12, q, "position", "rad",
                 lambda j: f"above the upper limit {hi[j]:.6g}"),
                (np.abs(qd) > vmax * (1 + 1e-12), qd, "speed", "rad/s",
                 lambda j: f"beyond the limit {vmax[j]:.6g}"),
            ]
            first: tuple[int, str] | None = None
            for mask, val, what, unit, why in viol:
                if mask.any():
                    i, j = np.argwhere(mask)[0]
                    if first is None or i < first[0]:
                        first = (
                            int(i),
                            f"trajectory '{self.name}': joint '{names[j]}' {what} "
                            f"{val[i, j]:.6g} {unit} at t = {ts[a + i]:.4f} s is {why(j)}",
                        )
            if first is not None:
                raise TrajectoryError(first[1])


# --------------------------------------------------------------------- joint sines
def _ramp_weights(x: Any, r: float) -> tuple[Any, Any, Any]:
    """The ramp g = 10 x^3 - 15 x^4 + 6 x^5 at x = t / r and its time derivatives g', g''
    (floats or arrays alike)."""
    g = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
    g1 = 30.0 * x * x * (1.0 - x) ** 2 / r
    g2 = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (r * r)
    return g, g1, g2


class JointSines(Trajectory):
    """q_d,i(t) = offset_i + s(t) A_i sin(2 pi f_i t + phase_i), per joint (thesis §6.6).

    With phase 0 and no ramp, q_d(0) sits at the offset while qd_d(0) = 2 pi f A, the
    sine's full speed: start the plant on the trajectory (q(0) = q_d(0),
    qd(0) = qd_d(0)), as adaptive laws are kicked by an initial velocity error
    (docs/references.md §3). Alternatively `ramp` > 0 fades the sine in with the quintic
    smoothstep s(t) = 10 r^3 - 15 r^4 + 6 r^5, r = t / ramp, so q_d(0) = offset and
    qd_d(0) = qdd_d(0) = 0; the derivatives include the product-rule terms of s.
    """

    def __init__(self, amplitude: Any, frequency_hz: Any, phase: Any = 0.0, offset: Any = 0.0,
                 *, ramp: float = 0.0, dof: int | None = None, name: str = "traj") -> None:
        n = dof
        for v in (amplitude, frequency_hz, phase, offset):
            if np.ndim(v) == 1:
                n = len(v)
                break
        if n is None:
            raise ValueError(f"{name}: give dof when every parameter is a scalar")
        self._A = as_vector(amplitude, n, f"{name}: amplitude")
        self._f = as_vector(frequency_hz, n, f"{name}: frequency_hz")
        self._phi = as_vector(phase, n, f"{name}: phase")
        self._off = as_vector(offset, n, f"{name}: offset")
        if np.any(self._f < 0.0):
            raise ValueError(f"{name}: frequency_hz must be >= 0, got {self._f.tolist()}")
        ramp = float(ramp)
        if not (math.isfinite(ramp) and ramp >= 0.0):
            raise ValueError(f"{name}: ramp must be finite and >= 0, got {ramp}")
        self._ramp = ramp
        self._w = _TWO_PI * self._f
        self._Aw = self._A * self._w
        self._Aw2 = self._A * self._w**2
        self._arg = np.empty(n)
        self._s = np.empty(n)
        self._c = np.empty(n)
        self._init_trajectory(n, name, {
            "amplitude": self._A.copy(), "frequency_hz": self._f.copy(),
            "phase": self._phi.copy(), "offset": self._off.copy(), "ramp": ramp,
        })
        # Per-step path: q, qd, qdd are the rows of one (3, n) buffer and come from one
        # sin over [w t + phi, w t + phi + pi/2 (the cosine), w t + phi]: five ufunc calls.
        self._qqq = np.empty((3, n))
        self._q, self._qd, self._qdd = self._qqq
        self._out.update(q_d=self._q, qd_d=self._qd, qdd_d=self._qdd)
        self._w3 = np.concatenate([self._w] * 3)
        self._phi3 = np.concatenate([self._phi, self._phi + 0.5 * np.pi, self._phi])
        self._coef3 = np.stack([self._A, self._Aw, -self._Aw2])
        self._arg3 = np.empty(3 * n)
        self._arg3x3 = self._arg3.reshape(3, n)

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        if self._ramp != 0.0 and t < self._ramp:
            self._eval(t, self._q, self._qd, self._qdd)
            return self._out
        arg = self._arg3
        np.multiply(self._w3, t, out=arg)
        arg += self._phi3
        np.sin(arg, out=arg)
        np.multiply(self._coef3, self._arg3x3, out=self._qqq)
        self._q += self._off
        return self._out

    @classmethod
    def irb6620_default(cls, *, ramp: float = 0.0, name: str = "traj") -> JointSines:
        """Sines for the IRB 6620 (the thesis does not print its values).

        Offsets [0, 0.3, -0.3, 0, 0.6, 0] rad keep the arm upright and the wrist bent
        (away from the q5 = 0 wrist singularity, which matters only for operational
        space). Amplitudes [0.8, 0.4, 0.4, 1.0, 0.8, 1.2] rad at [0.2, 0.25, 0.25, 0.2,
        0.25, 0.2] Hz give peak speeds A*2*pi*f = [1.01, 0.63, 0.63, 1.26, 1.26, 1.51]
        rad/s, 40-60 % of Table 6.2's limits, and ranges well inside the joint ranges;
        different frequencies per joint excite the mass estimates (persistent
        excitation). The torques stay below Table 6.2's limits for the true model and
        the x1.5 model (checked in tests/test_controllers_trajectory.py).
        """
        return cls(
            amplitude=[0.8, 0.4, 0.4, 1.0, 0.8, 1.2],
            frequency_hz=[0.2, 0.25, 0.25, 0.2, 0.25, 0.2],
            offset=[0.0, 0.3, -0.3, 0.0, 0.6, 0.0],
            ramp=ramp,
            name=name,
        )

    def _eval(self, t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        arg, s, c = self._arg, self._s, self._c
        np.multiply(self._w, t, out=arg)
        arg += self._phi
        np.sin(arg, out=s)
        np.cos(arg, out=c)
        r = self._ramp
        if r == 0.0 or t >= r:
            np.multiply(self._A, s, out=q)
            q += self._off
            np.multiply(self._Aw, c, out=qd)
            np.multiply(self._Aw2, s, out=qdd)
            np.negative(qdd, out=qdd)
            return
        g, g1, g2 = _ramp_weights(max(t, 0.0) / r, r)
        # q = off + g A sin; qd = g' A sin + g A w cos; qdd = g'' A sin + 2 g' A w cos
        # - g A w^2 sin
        np.multiply(self._A, s, out=q)      # A sin
        np.multiply(self._Aw, c, out=qd)    # A w cos
        np.multiply(self._Aw2, s, out=qdd)  # A w^2 sin
        qdd *= -g
        qdd += g2 * q
        qdd += (2.0 * g1) * qd
        qd *= g
        qd += g1 * q
        q *= g
        q += self._off

    def _sample_into(self, ts: np.ndarray, Q: np.ndarray, QD: np.ndarray,
                     QDD: np.ndarray) -> None:
        # _eval's arithmetic on all times at once (the check's 20 001 samples in ~5 ms,
        # not 0.2 s); rows equal evaluate(t)'s to within an ulp.
        arg = np.multiply(self._w, ts[:, None])
        arg += self._phi
        s = np.sin(arg)
        np.cos(arg, out=arg)
        np.multiply(self._A, s, out=Q)
        np.multiply(self._Aw, arg, out=QD)
        np.multiply(self._Aw2, s, out=QDD)
        np.negative(QDD, out=QDD)
        r = self._ramp
        ramping = np.flatnonzero(ts < r) if r != 0.0 else ()
        if len(ramping):
            g, g1, g2 = _ramp_weights((np.maximum(ts[ramping], 0.0) / r)[:, None], r)
            a_s, aw_c = Q[ramping], QD[ramping]
            QDD[ramping] = QDD[ramping] * g + g2 * a_s + (2.0 * g1) * aw_c
            QD[ramping] = aw_c * g + g1 * a_s
            Q[ramping] = a_s * g
        Q += self._off


# --------------------------------------------------------------------- quintic
class QuinticWaypoints(Trajectory):
    """Point-to-point quintic moves through joint waypoints, at rest at each one.

    Between waypoints k and k+1 (times t_k < t_{k+1}), q = p_k + (p_{k+1} - p_k) s(r),
    r = (t - t_k)/(t_{k+1} - t_k), s = 10 r^3 - 15 r^4 + 6 r^5 (minimum jerk), so
    velocity and acceleration vanish at every waypoint. Before the first time and after
    the last the trajectory holds the end waypoint.
    """

    def __init__(self, times: Any, waypoints: Any, *, name: str = "traj") -> None:
        ts = as_vector(times, None, f"{name}: times")
        wp = np.array(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[0] != ts.size or ts.size < 2:
            raise ValueError(
                f"{name}: waypoints must have shape (len(times) >= 2, dof), got {wp.shape} for "
                f"{ts.size} times"
            )
        if not np.all(np.isfinite(wp)):
            raise ValueError(f"{name}: waypoints are not finite")
        d = np.diff(ts)
        if np.any(d <= 0.0):
            k = int(np.flatnonzero(d <= 0.0)[0])
            raise ValueError(
                f"{name}: times must increase strictly; times[{k + 1}] = {ts[k + 1]} <= "
                f"times[{k}] = {ts[k]}"
            )
        self._t = ts.tolist()
        self._p = [wp[k].copy() for k in range(ts.size)]
        self._dp = [wp[k + 1] - wp[k] for k in range(ts.size - 1)]
        self._T = d.tolist()
        self._init_trajectory(wp.shape[1], name, {"times": ts.copy(), "waypoints": wp.copy()})

    def _eval(self, t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        ts = self._t
        if t <= ts[0] or t >= ts[-1]:
            q[:] = self._p[0] if t <= ts[0] else self._p[-1]
            qd[:] = 0.0
            qdd[:] = 0.0
            return
        k = bisect.bisect_right(ts, t) - 1
        T = self._T[k]
        r = (t - ts[k]) / T
        s = r * r * r * (10.0 + r * (-15.0 + 6.0 * r))
        s1 = 30.0 * r * r * (1.0 - r) ** 2 / T
        s2 = 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (T * T)
        dp = self._dp[k]
        np.multiply(dp, s, out=q)
        q += self._p[k]
        np.multiply(dp, s1, out=qd)
        np.multiply(dp, s2, out=qdd)


# --------------------------------------------------------------------- ellipse
def _rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector w with exp([w]x) = R (angle in [0, pi])."""
    c = max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0)))
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    angle = math.acos(c)
    sn = math.sin(angle)
    if sn > 1e-6:
        return v * (angle / sn)
    if c > 0.0:  # small angle: v = w to second order
        return v
    # angle near pi: axis from the largest diagonal of (R + I) / 2
    B = 0.5 * (R + np.eye(3))
    k = int(np.argmax(np.diag(B)))
    axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
    axis /= np.linalg.norm(axis)
    return axis * angle


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors: np.cross's axis handling costs ~10x the product itself, and
    the preset ellipse's 401 nodes take 10 000 of them."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _jdot_qd(robot: Robot, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """dJ/dt qd for the flange twist [omega; v], world axes, by differentiating the
    columns J_i = [z_i; z_i x (p - o_i)] (revolute) or [0; z_i] (prismatic) along
    the motion: dz_i/dt = omega_i x z_i, with omega_i the angular velocity of body i."""
    T = robot.forward_kinematics(q)
    n = robot.dof
    types = robot.joint_types
    z = np.empty((n, 3))
    o = T[:n, :3, 3]
    axes = robot.joint_axes
    for i in range(n):
        z[i] = T[i, :3, :3] @ axes[i]
    p = T[n, :3, 3]
    omega = np.zeros(3)
    om = np.empty((n, 3))        # angular velocity of body i
    vo = np.empty((n, 3))        # velocity of origin o_i
    v = np.zeros(3)              # running velocity of the previous origin
    prev_o = np.zeros(3)
    for i in range(n):
        # origin o_i moves with body i-1
        v = v + _cross(omega, o[i] - prev_o)
        vo[i] = v
        prev_o = o[i]
        if types[i] == "revolute":
            omega = omega + z[i] * qd[i]
        else:
            v = v + z[i] * qd[i]
        om[i] = omega
    vp = v + _cross(omega, p - prev_o)
    out = np.zeros(6)
    for i in range(n):
        zd = _cross(om[i], z[i])
        if types[i] == "revolute":
            out[:3] += zd * qd[i]
            out[3:] += (_cross(zd, p - o[i]) + _cross(z[i], vp - vo[i])) * qd[i]
        else:
            out[3:] += zd * qd[i]
    return out


class EllipseTrajectory(Trajectory):
    """A flange ellipse at fixed tool orientation, turned into joint space (thesis §6.7).

    Path: p(t) = centre + a cos(theta) u + b sin(theta) v, theta = 2 pi t / period,
    with (u, v) an orthonormal basis of the ellipse's plane (`axes`, or derived from
    `normal`), and the flange orientation held at `orientation` (default: the flange
    orientation at `q_seed`). At construction the inverse kinematics is solved by
    damped least squares on the SOA Jacobian (position and orientation) at
    `samples_per_period` + 1 nodes, continuing from `q_seed`; at each node
    qd = J^-1 [0; p'] and qdd = J^-1 ([0; p''] - J' qd) (J' qd from the analytic
    column derivatives). A quintic Hermite per interval then matches q, qd and qdd at
    both nodes, so the block's outputs are C2 and exact derivatives of each other; the
    trajectory repeats with the period.

    Rejected at construction (TrajectoryError): a node the IK cannot reach to 1e-10 m
    (and 1e-10 rad), a node with smallest singular value of J below
    `min_singular_value` (distance to singularity), a node outside the joint ranges,
    and an IK that does not close on itself after one period.
    """

    def __init__(
        self,
        robot: Robot,
        centre: Any,
        semi_axes: Any,
        period: float,
        *,
        normal: Any = (1.0, 0.0, 0.0),
        axes: Any = None,
        orientation: Any = None,
        q_seed: Any = None,
        samples_per_period: int = 400,
        min_singular_value: float = 0.05,
        name: str = "traj",
    ) -> None:
        n = robot.dof
        c = as_vector(centre, 3, f"{name}: centre")
        ab = as_vector(semi_axes, 2, f"{name}: semi_axes")
        if np.any(ab <= 0.0):
            raise ValueError(f"{name}: semi_axes must be > 0, got {ab.tolist()}")
        period = float(period)
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"{name}: period must be finite and > 0, got {period}")
        if axes is not None:
            uv = np.array(axes, dtype=float)
            if uv.shape != (2, 3) or not np.all(np.isfinite(uv)):
                raise ValueError(f"{name}: axes must be two 3-vectors (u, v), got {uv.shape}")
            if not np.allclose(uv @ uv.T, np.eye(2), atol=1e-9):
                raise ValueError(f"{name}: axes (u, v) must be orthonormal")
            u, v = uv[0], uv[1]
        else:
            nrm = as_vector(normal, 3, f"{name}: normal")
            ln = np.linalg.norm(nrm)
            if ln < 1e-12:
                raise ValueError(f"{name}: normal has zero length")
            nrm = nrm / ln
            ref = np.array([0.0, 1.0, 0.0]) if abs(nrm[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
            u = ref - (ref @ nrm) * nrm
            u /= np.linalg.norm(u)
            v = np.cross(nrm, u)
        qs = np.zeros(n) if q_seed is None else as_vector(q_seed, n, f"{name}: q_seed")
        if orientation is None:
            Rd = robot.tip_pose(qs)[:3, :3].copy()
        else:
            Rd = np.array(orientation, dtype=float)
            if Rd.shape != (3, 3) or not np.allclose(Rd @ Rd.T, np.eye(3), atol=1e-9) or \
                    np.linalg.det(Rd) < 0.0:
                raise ValueError(f"{name}: orientation must be a 3x3 rotation matrix")
        N = int(samples_per_period)
        if N < 8:
            raise ValueError(f"{name}: samples_per_period must be >= 8, got {N}")
        self._robot = robot
        self._c, self._a, self._b, self._u, self._v = c, ab[0], ab[1], u, v
        self._period, self._Rd, self._N = period, Rd, N
        self._h = period / N
        self._init_trajectory(n, name, {
            "centre": c.copy(), "semi_axes": ab.copy(), "period": period, "u": u.copy(),
            "v": v.copy(), "orientation": Rd.copy(), "q_seed": qs.copy(),
            "samples_per_period": N, "min_singular_value": float(min_singular_value),
        })
        self._solve_nodes(qs, float(min_singular_value))
        self._y = np.empty(3 * n)
        self._bind_outputs()

    def _bind_outputs(self) -> None:
        # The block's outputs q_d, qd_d, qdd_d are the thirds of one buffer: Horner's rule
        # (_horner) writes all three at once.
        n = self.dof
        self._q, self._qd, self._qdd = self._y[:n], self._y[n:2 * n], self._y[2 * n:]
        self._out.update(q_d=self._q, qd_d=self._qd, qdd_d=self._qdd)

    def __setstate__(self, state: dict[str, Any]) -> None:
        # A copy (copy.deepcopy, as the scenarios' cached preset, or pickle) gets views
        # into its own buffer: copying the arrays one by one would part them.
        self.__dict__.update(state)
        self._bind_outputs()

    # ---------------------------------------------------------------- path
    def flange_path(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired flange position, velocity and acceleration (world) at t."""
        w = _TWO_PI / self._period
        th = w * t
        ca, sa = math.cos(th), math.sin(th)
        p = self._c + self._a * ca * self._u + self._b * sa * self._v
        pd = w * (-self._a * sa * self._u + self._b * ca * self._v)
        pdd = -w * w * (self._a * ca * self._u + self._b * sa * self._v)
        return p, pd, pdd

    @property
    def orientation(self) -> np.ndarray:
        return self._Rd.copy()

    def _ik(self, q: np.ndarray, p_d: np.ndarray, t: float, max_iter: int) -> np.ndarray:
        robot = self._robot
        damping = 1e-6 * np.eye(6)  # lambda^2 I
        J = np.empty((6, self.dof))
        err = np.empty(6)
        for _ in range(max_iter):
            T = robot.tip_pose(q)
            err[:3] = _rotation_log(self._Rd @ T[:3, :3].T)
            err[3:] = p_d - T[:3, 3]
            if np.max(np.abs(err)) < 1e-11:
                return q
            robot.jacobian(q, out=J)
            # damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 err
            dq = J.T @ np.linalg.solve(J @ J.T + damping, err)
            step = np.max(np.abs(dq))
            if step > 0.2:
                dq *= 0.2 / step
            q = q + dq
        T = robot.tip_pose(q)
        pos_err = np.linalg.norm(p_d - T[:3, 3])
        ori_err = np.linalg.norm(_rotation_log(self._Rd @ T[:3, :3].T))
        if pos_err > 1e-10 or ori_err > 1e-10:
            raise TrajectoryError(
                f"trajectory '{self.name}': flange point {np.round(p_d, 4).tolist()} m at "
                f"t = {t:.4f} s is unreachable at the requested orientation (inverse "
                f"kinematics stalled {pos_err:.3g} m / {ori_err:.3g} rad away)"
            )
        return q

    def _solve_nodes(self, q_seed: np.ndarray, smin: float) -> None:
        robot, n, N, h = self._robot, self.dof, self._N, self._h
        lim = robot.joint_limits
        names = robot.joint_names
        Q = np.empty((N + 1, n))
        QD = np.empty((N + 1, n))
        QDD = np.empty((N + 1, n))
        J = np.empty((6, n))
        q = q_seed.copy()
        rhs = np.zeros(6)
        self.min_singular_value = math.inf
        for k in range(N + 1):
            t = k * h
            p, pd, pdd = self.flange_path(t)
            q = self._ik(q, p, t, 200 if k == 0 else 50)
            robot.jacobian(q, out=J)
            sv = np.linalg.svd(J, compute_uv=False)
            self.min_singular_value = min(self.min_singular_value, float(sv[-1]))
            if sv[-1] < smin:
                raise TrajectoryError(
                    f"trajectory '{self.name}': too close to a singularity at t = {t:.4f} s "
                    f"(smallest singular value of J {sv[-1]:.4g} < {smin}) at q = "
                    f"{np.round(q, 4).tolist()}"
                )
            for j in range(n):
                if not (lim.position[j, 0] <= q[j] <= lim.position[j, 1]):
                    raise TrajectoryError(
                        f"trajectory '{self.name}': joint '{names[j]}' position {q[j]:.6g} rad "
                        f"at t = {t:.4f} s is outside its range "
                        f"[{lim.position[j, 0]:.6g}, {lim.position[j, 1]:.6g}]"
                    )
            Q[k] = q
            rhs[:3] = 0.0
            rhs[3:] = pd
            QD[k] = np.linalg.solve(J, rhs)
            rhs[:] = -_jdot_qd(robot, q, QD[k])
            rhs[3:] += pdd
            QDD[k] = np.linalg.solve(J, rhs)
        if np.max(np.abs(Q[N] - Q[0])) > 1e-8:
            raise TrajectoryError(
                f"trajectory '{self.name}': inverse kinematics does not close after one period "
                f"(|q(T) - q(0)| = {np.max(np.abs(Q[N] - Q[0])):.3g} rad): the path crosses "
                f"into another IK branch"
            )
        Q[N], QD[N], QDD[N] = Q[0], QD[0], QDD[0]
        self.nodes = (Q, QD, QDD)
        # Quintic Hermite on r in [0, 1] with scaled end derivatives V = h qd, A = h^2 qdd.
        p0, p1 = Q[:-1], Q[1:]
        V0, V1 = h * QD[:-1], h * QD[1:]
        A0, A1 = h * h * QDD[:-1], h * h * QDD[1:]
        dp = p1 - p0
        C = np.empty((N, 6, n))
        C[:, 0] = p0
        C[:, 1] = V0
        C[:, 2] = 0.5 * A0
        C[:, 3] = 10.0 * dp - 6.0 * V0 - 4.0 * V1 - 0.5 * (3.0 * A0 - A1)
        C[:, 4] = -15.0 * dp + 8.0 * V0 + 7.0 * V1 + 0.5 * (3.0 * A0 - 2.0 * A1)
        C[:, 5] = 6.0 * dp - 3.0 * (V0 + V1) - 0.5 * (A0 - A1)
        j = np.arange(6.0)
        self._C = C
        C1 = C[:, 1:] * (j[1:, None] / h)
        C2 = C[:, 2:] * ((j[2:] * (j[2:] - 1.0))[:, None] / (h * h))
        # q, qd and qdd side by side for Horner's rule: row j of D[k] holds their
        # coefficients of r^j (zero where a derivative has no such term). Elementwise
        # products and sums only: every CPU rounds them alike, and so does the native
        # kernel (controllers/cpp/kernels.cpp); a BLAS dot product's summation order
        # depends on the CPU's kernel, and a last bit apart grows along a closed loop.
        D = np.zeros((N, 6, 3 * n))
        D[:, :, :n] = C
        D[:, :5, n:2 * n] = C1
        D[:, :4, 2 * n:] = C2
        self._D = D

    def _interval(self, t: float) -> tuple[int, float]:
        """The node interval k of t and the position r in [0, 1] within it."""
        x = (t % self._period) / self._h
        k = int(x)
        if k >= self._N:  # t % period rounding up to the period
            k = self._N - 1
        return k, x - k

    @staticmethod
    def _horner(D: np.ndarray, r: Any, y: np.ndarray) -> None:
        """[q; qd; qdd] into y: ((D5 r + D4) r + ...) r + D0, for one time (D (6, 3n), r a
        float, y (3n,)) or many (D (m, 6, 3n), r (m, 1), y (m, 3n)): the same operations."""
        np.multiply(D[..., 5, :], r, out=y)
        for j in (4, 3, 2, 1):
            y += D[..., j, :]
            y *= r
        y += D[..., 0, :]

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        k, r = self._interval(t)
        self._horner(self._D[k], r, self._y)
        return self._out

    def _eval(self, t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        n, y = self.dof, np.empty(3 * self.dof)  # not the block's outputs: evaluate() is pure
        k, r = self._interval(t)
        self._horner(self._D[k], r, y)
        q[:], qd[:], qdd[:] = y[:n], y[n:2 * n], y[2 * n:]

    def _sample_into(self, ts: np.ndarray, Q: np.ndarray, QD: np.ndarray,
                     QDD: np.ndarray) -> None:
        # _horner on all times at once, the same elementwise operations (rows equal
        # evaluate(t)'s bit for bit; the check's 20 001 samples in ~10 ms, not 0.2 s).
        n = self.dof
        x = np.mod(ts, self._period) / self._h
        k = np.minimum(x.astype(np.intp), self._N - 1)  # x >= 0: truncation is int(x)
        y = np.empty((ts.size, 3 * n))
        self._horner(self._D[k], (x - k)[:, None], y)
        Q[:], QD[:], QDD[:] = y[:, :n], y[:, n:2 * n], y[:, 2 * n:]

    @classmethod
    def irb6620_default(cls, robot: Robot, *, name: str = "traj") -> EllipseTrajectory:
        """An ellipse the IRB 6620 can draw: vertical (y-z plane, in front of the robot),
        semi-axes 0.30 m (horizontal) x 0.20 m, period 4 s (peak flange speed 0.47 m/s).

        The seed q = [0, 0.3, -0.3, 0, 0.9, 0] rad puts the flange about 1.7 m forward
        and 1.5 m up with the tool pointing down-forward; the wrist stays bent (q5 near
        0.9 rad, far from the q5 = 0 wrist singularity), the elbow stays away from full
        stretch, and the shoulder never crosses the axis-1 line (shoulder singularity).
        The ellipse is centred on the seed's flange position and kept at the seed's
        orientation. Ranges, speed limits and singular values are checked at
        construction and by `check` (tests/test_controllers_trajectory.py).
        """
        q_seed = np.array([0.0, 0.3, -0.3, 0.0, 0.9, 0.0])
        centre = robot.tip_pose(q_seed)[:3, 3]
        return cls(robot, centre, (0.30, 0.20), 4.0, normal=(1.0, 0.0, 0.0), q_seed=q_seed,
                   name=name)


# --------------------------------------------------------------------- Fourier series
class FourierTrajectory(Trajectory):
    """A periodic excitation trajectory: per joint a finite Fourier series (Swevers,
    Ganseman, Tükel, De Schutter & Van Brussel, "Optimal robot excitation and
    identification", IEEE Trans. Robot. Autom. 13(5):730-740, 1997), with harmonics
    l = 1..L of the base frequency omega_f [rad/s]:

        q_i(t)   = q0_i + sum_l [a_il / (l w) sin(l w t) - b_il / (l w) cos(l w t)]
        qd_i(t)  = sum_l [a_il cos(l w t) + b_il sin(l w t)]
        qdd_i(t) = sum_l l w [-a_il sin(l w t) + b_il cos(l w t)]

    so a_il, b_il are velocity amplitudes [rad/s] and the motion repeats with the period
    2 pi / omega_f: an identification run can average over whole periods, and the
    regressor stacked over one period is that of any number of periods.

    Start: q_d(0) = q0 - sum_l b_il / (l w); qd_d(0) = sum_l a_il and
    qdd_d(0) = w sum_l l b_il. Coefficients with both sums zero (`starts_at_rest`, what
    `controllers.optimise_excitation` returns) start at rest, so a plant started on the
    trajectory (the scenarios' `[plant] start = "trajectory"`) starts at rest too, with no
    jump in position, velocity or acceleration.
    """

    def __init__(self, a: Any, b: Any, omega_f: float, q0: Any = 0.0, *,
                 name: str = "traj") -> None:
        A = np.array(a, dtype=float)
        B = np.array(b, dtype=float)
        if A.ndim == 1:  # one harmonic per joint given as a vector
            A, B = A[:, None], (B[:, None] if B.ndim == 1 else B)
        if A.ndim != 2 or A.shape[1] < 1 or B.shape != A.shape:
            raise ValueError(f"{name}: a and b must be (dof, harmonics) arrays of one shape, "
                             f"got {A.shape} and {B.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise ValueError(f"{name}: the coefficients a, b are not finite")
        w = float(omega_f)
        if not (math.isfinite(w) and w > 0.0):
            raise ValueError(f"{name}: omega_f must be finite and > 0 [rad/s], got {omega_f}")
        n, L = A.shape
        self._a, self._b, self._wf = A, B, w
        self._q0 = as_vector(q0, n, f"{name}: q0")
        lw = w * np.arange(1, L + 1, dtype=float)          # l w, l = 1..L
        self._init_trajectory(n, name, {
            "a": A.copy(), "b": B.copy(), "omega_f": w, "q0": self._q0.copy(),
            "harmonics": L, "period": _TWO_PI / w,
        })
        # One (3n, 2L) matrix maps [sin(l w t); cos(l w t)] to [q - q0; qd; qdd].
        C = np.empty((3, n, 2 * L))
        C[0, :, :L], C[0, :, L:] = A / lw, -B / lw
        C[1, :, :L], C[1, :, L:] = B, A
        C[2, :, :L], C[2, :, L:] = -A * lw, B * lw
        self._C = C.reshape(3 * n, 2 * L)
        self._freq2 = np.concatenate([lw, lw])
        self._phase2 = np.concatenate([np.zeros(L), np.full(L, 0.5 * math.pi)])
        self._sc = np.empty(2 * L)
        self._qqq = np.empty((3, n))
        self._q, self._qd, self._qdd = self._qqq
        self._scratch = np.empty((3, n))
        self._out.update(q_d=self._q, qd_d=self._qd, qdd_d=self._qdd)

    @property
    def period(self) -> float:
        """2 pi / omega_f [s]."""
        return _TWO_PI / self._wf

    @property
    def starts_at_rest(self) -> bool:
        """qd_d(0) = qdd_d(0) = 0 (to rounding)."""
        _, qd, qdd = self.evaluate(0.0)
        scale = max(1.0, float(np.max(np.abs(self._a)) + np.max(np.abs(self._b))))
        return bool(np.max(np.abs(qd)) <= 1e-12 * scale and
                    np.max(np.abs(qdd)) <= 1e-12 * scale * self._wf * self._a.shape[1])

    def amplitude_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per joint, bounds valid at every t (triangle inequality over the harmonics):
        |q - q0| <= sum_l c_l / (l w), |qd| <= sum_l c_l, |qdd| <= sum_l l w c_l,
        c_l = sqrt(a_l^2 + b_l^2)."""
        c = np.hypot(self._a, self._b)
        lw = self._wf * np.arange(1, c.shape[1] + 1)
        return (c / lw).sum(axis=1), c.sum(axis=1), (c * lw).sum(axis=1)

    def to_dict(self) -> dict[str, Any]:
        """The coefficients, JSON-ready (the inverse of `from_dict`)."""
        return {"omega_f": self._wf, "period": self.period, "harmonics": self._a.shape[1],
                "q0": self._q0.tolist(), "a": self._a.tolist(), "b": self._b.tolist()}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], *, name: str = "traj") -> FourierTrajectory:
        """A trajectory from `to_dict`'s fields (`a`, `b`, `omega_f`, `q0`)."""
        missing = [k for k in ("a", "b", "omega_f", "q0") if k not in doc]
        if missing:
            raise ValueError(f"{name}: Fourier coefficients lack the field(s) "
                             f"{', '.join(missing)}")
        return cls(doc["a"], doc["b"], doc["omega_f"], doc["q0"], name=name)

    def _fill(self, t: float, qqq: np.ndarray) -> None:
        """[q; qd; qdd] at t into the (3, n) array qqq: one sin over 2L arguments (the
        cosines as sines shifted by pi/2) and one matrix-vector product."""
        sc = self._sc
        np.multiply(self._freq2, t, out=sc)
        sc += self._phase2
        np.sin(sc, out=sc)                       # [sin(l w t); cos(l w t)]
        np.dot(self._C, sc, out=qqq.reshape(-1))
        qqq[0] += self._q0

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        self._fill(t, self._qqq)
        return self._out

    def _eval(self, t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        # not through the output buffers: evaluate() between steps leaves them alone
        self._fill(t, self._scratch)
        q[:], qd[:], qdd[:] = self._scratch
