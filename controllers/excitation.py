"""Excitation trajectories for parameter estimation: an adaptive law identifies every
parameter only on a trajectory that excites them all.

A periodic trajectory excites every estimated parameter when the regressor stacked over
its samples is well conditioned: the least-squares (composite) estimate's error in the
worst-excited direction grows with the condition number (Gautier & Khalil, "Exciting
trajectories for the identification of base inertial parameters of robots", IJRR 11(4),
1992; Swevers, Ganseman, Tükel, De Schutter & Van Brussel, IEEE Trans. Robot. Autom.
13(5), 1997). `optimise_excitation` chooses the coefficients of a `FourierTrajectory`
that minimise that condition number within the robot's ranges, speed and torque limits.

The criterion is the regressor the study's adaptive law uses: the masses-only regressor W
(tau = W(q, qd, qdd) m, controllers/adaptive.py), its rows weighted by 1 / tau_max as the
composite law's R^1/2 weights the torque prediction error, its columns scaled by the
robot's masses so that the condition number is that of the estimate *ratios*
m_hat_i / m_i (what `estimate_ratio` reports): cond(R^1/2 W_stack diag(m)). The full
ten-parameter regressor (`regressor="full"`) is offered too, restricted to a set of base
parameters (the columns that stay independent, found by pivoted QR), since many of its
10 n parameters never act on the torques; its columns have no natural scale (many nominal
values are zero), so each is divided by a fixed reference: its RMS over random states
across the ranges. The scale must not follow the trajectory: a column normalised on the
trajectory itself would look well excited however small its torques are.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plant.robot import Robot

from .trajectory import FourierTrajectory, Trajectory

REGRESSORS = ("masses", "full")
_BIG = 1e3  # stands for an unlimited range or speed in the constraints


def fourier_states(a: np.ndarray, b: np.ndarray, omega_f: float, q0: np.ndarray,
                   times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, QD, QDD), each (len(times), n), of the Fourier series of `FourierTrajectory`
    evaluated at all times at once (the optimisation's inner loop)."""
    L = a.shape[1]
    lw = omega_f * np.arange(1, L + 1)
    arg = np.outer(times, lw)
    S, C = np.sin(arg), np.cos(arg)
    Q = q0 + S @ (a / lw).T - C @ (b / lw).T
    QD = C @ a.T + S @ b.T
    QDD = (C * lw) @ b.T - (S * lw) @ a.T
    return Q, QD, QDD


def _torque_scale(robot: Robot) -> np.ndarray:
    lim = robot.joint_limits.torque
    return np.where(np.isfinite(lim), lim, 1.0)


def base_columns(robot: Robot, *, seed: int = 0, states: int = 60
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A set of base parameters of the full regressor (10 per link): the indices of the
    columns pivoted QR keeps independent over random states (seeded: positions uniform in
    the ranges, speeds and accelerations standard normal), in order, and each column's RMS
    over those states (rows weighted by 1 / tau_max), the criterion's fixed column scale."""
    rng = np.random.default_rng(seed)
    lim = robot.joint_limits
    w = 1.0 / _torque_scale(robot)
    lo = np.where(np.isfinite(lim.position[:, 0]), lim.position[:, 0], -math.pi)
    hi = np.where(np.isfinite(lim.position[:, 1]), lim.position[:, 1], math.pi)
    n = robot.dof
    Y = np.vstack([w[:, None] * robot.regressor(rng.uniform(lo, hi), rng.normal(size=n),
                                                rng.normal(size=n)) for _ in range(states)])
    norms = np.linalg.norm(Y, axis=0)
    live = norms > 1e-9 * norms.max()
    Yn = Y[:, live] / norms[live]
    import scipy.linalg  # here, not at import: a simulation never designs (~0.3 s import)

    _, R, piv = scipy.linalg.qr(Yn, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > 1e-8 * d[0]))
    cols = np.sort(np.flatnonzero(live)[piv[:rank]])
    return cols, norms[cols] / math.sqrt(Y.shape[0])


def mass_regressors(robot: Robot, Q: np.ndarray, QD: np.ndarray, QDD: np.ndarray
                    ) -> np.ndarray:
    """The masses-only regressor W(q, qd, qdd) at each state, shape (N, n, c)."""
    W = np.empty((Q.shape[0], robot.dof, robot.mass_parameters.size))
    reg = robot.mass_regressor
    for k in range(Q.shape[0]):
        reg(Q[k], QD[k], QDD[k], W[k])
    return W


def stacked_regressor(robot: Robot, Q: np.ndarray, QD: np.ndarray, QDD: np.ndarray, *,
                      regressor: str = "masses",
                      columns: tuple[np.ndarray, np.ndarray] | None = None,
                      W: np.ndarray | None = None) -> np.ndarray:
    """The criterion's matrix: the regressor at each state, rows weighted by 1 / tau_max,
    stacked; columns scaled by the masses (`masses`), or (`full`) restricted to the base
    columns and divided by their reference scales (`columns`: what `base_columns(robot)`
    returns, its default). `W`: the masses-only regressors at the states when already
    computed (`mass_regressors`)."""
    if regressor not in REGRESSORS:
        raise ValueError(f"regressor = {regressor!r}; allowed: {', '.join(REGRESSORS)}")
    n, N = robot.dof, Q.shape[0]
    w = 1.0 / _torque_scale(robot)
    if regressor == "masses":
        m = robot.mass_parameters
        out = mass_regressors(robot, Q, QD, QDD) if W is None else W.copy()
        out *= w[None, :, None]
        out *= m
        return out.reshape(N * n, m.size)
    cols, scale = base_columns(robot) if columns is None else columns
    Y = np.empty((N, n, 10 * n))
    for k in range(N):
        robot.regressor(Q[k], QD[k], QDD[k], Y[k])
    return (Y * w[None, :, None]).reshape(N * n, 10 * n)[:, cols] / scale


def condition_number(matrix: np.ndarray) -> float:
    """Largest over smallest singular value (inf when rank deficient)."""
    s = np.linalg.svd(matrix, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0.0 else math.inf


def regressor_condition(robot: Robot, trajectory: Trajectory, times: Any, *,
                        regressor: str = "masses") -> float:
    """The excitation criterion of any trajectory block over the given sample times (for a
    fair comparison give each trajectory whole periods of its own, or the same run
    window)."""
    Q, QD, QDD = trajectory.sample(times)
    return condition_number(stacked_regressor(robot, Q, QD, QDD, regressor=regressor))


@dataclass
class Excitation:
    """What `optimise_excitation` found: the trajectory, its condition number, the best
    start's initial condition number, the settings and the optimiser's report."""

    trajectory: FourierTrajectory
    condition: float
    condition_start: float
    settings: dict[str, Any]
    success: bool
    message: str
    evaluations: int
    starts: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the file `soacosim excitation` writes; `FourierTrajectory.from_dict`
        reads its coefficients back)."""
        return {**self.trajectory.to_dict(), "condition": self.condition,
                "condition_start": self.condition_start, "settings": self.settings,
                "optimiser": {"success": self.success, "message": self.message,
                              "evaluations": self.evaluations, "starts": self.starts}}


class _Problem:
    """Variables x = [q0 (n); a_l (n, L-1); b_l (n, L-1)]; the last harmonic's
    coefficients follow from starting at rest: a_L = -sum_{l<L} a_l (qd(0) = 0) and
    b_L = -sum_{l<L} l b_l / L (qdd(0) = 0). One evaluation gives the objective
    (log of the condition number) and every constraint (>= 0), cached by x."""

    def __init__(self, robot: Robot, L: int, omega_f: float, N: int, regressor: str,
                 position_margin: float, speed_fraction: float, torque_factor: float,
                 torque_fraction: float, min_height: float | None) -> None:
        self.robot, self.n, self.L, self.w = robot, robot.dof, L, omega_f
        self.times = np.arange(N) * (2.0 * math.pi / omega_f / N)
        self.regressor = regressor
        self.columns = base_columns(robot) if regressor == "full" else None
        lim = robot.joint_limits
        self.lo = np.where(np.isfinite(lim.position[:, 0]), lim.position[:, 0] +
                           position_margin, -_BIG)
        self.hi = np.where(np.isfinite(lim.position[:, 1]), lim.position[:, 1] -
                           position_margin, _BIG)
        if np.any(self.lo >= self.hi):
            j = int(np.flatnonzero(self.lo >= self.hi)[0])
            raise ValueError(f"optimise_excitation: position_margin {position_margin} rad "
                             f"leaves no range for joint '{robot.joint_names[j]}'")
        self.vmax = speed_fraction * np.where(np.isfinite(lim.velocity), lim.velocity, _BIG)
        self.tau_lim = torque_fraction * lim.torque      # inf: no torque constraint
        self.torque_joints = np.flatnonzero(np.isfinite(lim.torque))
        self.m_tau = torque_factor * robot.mass_parameters
        self.min_height = min_height
        self.lw = omega_f * np.arange(1, L + 1)
        self._key: bytes | None = None
        self.evaluations = 0

    def coefficients(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, L = self.n, self.L
        q0 = x[:n]
        a = np.empty((n, L))
        b = np.empty((n, L))
        a[:, :-1] = x[n:n + n * (L - 1)].reshape(n, L - 1)
        b[:, :-1] = x[n + n * (L - 1):].reshape(n, L - 1)
        a[:, -1] = -a[:, :-1].sum(axis=1)
        b[:, -1] = -(b[:, :-1] * np.arange(1, L)).sum(axis=1) / L
        return a, b, q0

    def variables(self, a: np.ndarray, b: np.ndarray, q0: np.ndarray) -> np.ndarray:
        return np.concatenate([q0, a[:, :-1].ravel(), b[:, :-1].ravel()])

    def evaluate(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        key = x.tobytes()
        if key == self._key:
            return self._f, self._g
        self.evaluations += 1
        a, b, q0 = self.coefficients(x)
        c = np.sqrt(a * a + b * b + 1e-12)              # smooth |(a_l, b_l)|
        P = (c / self.lw).sum(axis=1)                    # |q - q0| bound
        V = c.sum(axis=1)                                # |qd| bound
        Q, QD, QDD = fourier_states(a, b, self.w, q0, self.times)
        W = mass_regressors(self.robot, Q, QD, QDD)
        A = stacked_regressor(self.robot, Q, QD, QDD, regressor=self.regressor,
                              columns=self.columns, W=W)
        # cond(A)^2 from the eigenvalues of the small Gram matrix A^T A (einsum: plain C
        # loops; a threaded LAPACK SVD of the tall A is 10-30x slower on a shared machine),
        # exact enough for condition numbers far below 1e8
        lam = np.linalg.eigvalsh(np.einsum("ki,kj->ij", A, A))
        f = 0.5 * float(np.log(lam[-1] / max(lam[0], 1e-300)))
        parts = [self.hi - q0 - P, q0 - P - self.lo, self.vmax - V]
        if self.torque_joints.size:
            # rigid-body torque of the model with masses x torque_factor: W (f m)
            tau = (W @ self.m_tau)[:, self.torque_joints]
            lim = self.tau_lim[self.torque_joints]
            parts += [((lim - tau) / lim).ravel(), ((lim + tau) / lim).ravel()]
        if self.min_height is not None:
            z = self.robot.tip_positions(Q)[:, 2]
            parts.append(z - self.min_height)
        self._key, self._f, self._g = key, f, np.concatenate(parts)
        return self._f, self._g

    def fun(self, x: np.ndarray) -> float:
        return self.evaluate(x)[0]

    def cons(self, x: np.ndarray) -> np.ndarray:
        return self.evaluate(x)[1]

    def _jacobians(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward differences of objective and constraints together (one evaluation per
        variable for both)."""
        key = x.tobytes()
        if getattr(self, "_jkey", None) == key:
            return self._df, self._dg
        f0, g0 = self.evaluate(x)
        f0, g0 = float(f0), g0.copy()
        h = 1e-6 * np.maximum(1.0, np.abs(x))
        df = np.empty(x.size)
        dg = np.empty((g0.size, x.size))
        for i in range(x.size):
            xp = x.copy()
            xp[i] += h[i]
            fp, gp = self.evaluate(xp)
            df[i] = (fp - f0) / h[i]
            dg[:, i] = (gp - g0) / h[i]
        self.evaluate(x)  # leave the cache at x
        self._jkey, self._df, self._dg = key, df, dg
        return df, dg

    def dfun(self, x: np.ndarray) -> np.ndarray:
        return self._jacobians(x)[0]

    def dcons(self, x: np.ndarray) -> np.ndarray:
        return self._jacobians(x)[1]

    def feasible(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(self.evaluate(x)[1] >= -tol))


def _initial(prob: _Problem, rng: np.random.Generator, q_centre: np.ndarray) -> np.ndarray:
    """A random start inside the position and speed bounds: coefficients drawn normal,
    then scaled to half the speed limit and half the room about q_centre."""
    n, L = prob.n, prob.L
    a = rng.normal(size=(n, L))
    b = rng.normal(size=(n, L))
    x = prob.variables(a, b, q_centre)
    a, b, q0 = prob.coefficients(x)
    c = np.hypot(a, b)
    P, V = (c / prob.lw).sum(axis=1), c.sum(axis=1)
    room = np.minimum(prob.hi - q_centre, q_centre - prob.lo)
    scale = np.minimum(0.5 * prob.vmax / V, 0.5 * np.maximum(room, 0.0) / P)
    return prob.variables(a * scale[:, None], b * scale[:, None], q_centre)


def _repair(prob: _Problem, dense: _Problem, a: np.ndarray, b: np.ndarray, q0: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Make an optimiser's end point strictly feasible (SLSQP may stop a little outside):
    q0 into the shrunk ranges, each joint's amplitudes scaled to its position and speed
    bounds, then all amplitudes shrunk by 1 % steps until the torque and height checks
    pass on the dense samples. Scaling keeps the start at rest. None: it took more than
    halving (not a near-feasible point)."""
    q0 = np.clip(q0, prob.lo, prob.hi)
    c = np.hypot(a, b)
    P, V = (c / prob.lw).sum(axis=1), c.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.minimum(prob.hi - q0, q0 - prob.lo) / P
        per = np.minimum(1.0, np.minimum(np.where(P > 0, room, 1.0),
                                         np.where(V > 0, prob.vmax / V, 1.0)))
    per = per * (1.0 - 1e-9)
    a, b = a * per[:, None], b * per[:, None]
    shrink = 1.0
    while not dense.feasible(dense.variables(shrink * a, shrink * b, q0), 0.0):
        shrink *= 0.99
        if shrink < 0.5:
            return None
    return shrink * a, shrink * b, q0, float(min(per.min(), 1.0) * shrink)


def _check_settings(*, regressor: str, harmonics: int, period: float, samples: int,
                    position_margin: float, speed_fraction: float, torque_factor: float,
                    torque_fraction: float, starts: int, maxiter: int
                    ) -> tuple[int, float, int]:
    """`optimise_excitation`'s settings checked before any work: (harmonics, period,
    samples) as int, float, int; a ValueError names the first bad one."""
    if regressor not in REGRESSORS:
        raise ValueError(f"regressor = {regressor!r}; allowed: {', '.join(REGRESSORS)}")
    L = int(harmonics)
    if L < 2:
        raise ValueError(f"harmonics must be >= 2 (one is fixed by starting at rest), "
                         f"got {harmonics}")
    period = float(period)
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError(f"period must be finite and > 0 s, got {period}")
    N = int(samples)
    if N < 2 * L + 1:
        raise ValueError(f"samples must be >= 2 harmonics + 1 = {2 * L + 1} (to resolve the "
                         f"highest harmonic), got {samples}")
    for name, v in (("speed_fraction", speed_fraction), ("torque_fraction", torque_fraction)):
        if not 0.0 < v <= 1.0:
            raise ValueError(f"{name} must be in (0, 1], got {v}")
    if not (position_margin >= 0.0 and torque_factor > 0.0 and starts >= 1 and maxiter >= 1):
        raise ValueError("need position_margin >= 0, torque_factor > 0, starts >= 1 and "
                         "maxiter >= 1")
    return L, period, N


def _centre(prob: _Problem, q_centre: Any) -> np.ndarray:
    """The positions the random starts are centred on: `q_centre`, or by default the
    middle of each shrunk range (0 for a joint without one)."""
    if q_centre is None:
        return np.where((prob.lo > -_BIG) & (prob.hi < _BIG), 0.5 * (prob.lo + prob.hi), 0.0)
    centre = np.asarray(q_centre, dtype=float)
    if centre.shape != (prob.n,):
        raise ValueError(f"q_centre needs {prob.n} values, got {centre.shape}")
    return centre


# One start's outcome when it ends inside the limits: (log condition, a, b, q0, the start's
# log condition, the optimiser's result, the amplitude scale `_repair` applied).
_Candidate = tuple[float, np.ndarray, np.ndarray, np.ndarray, float, Any, float]


def _optimise_start(prob: _Problem, dense: _Problem, x0: np.ndarray, k: int, maxiter: int
                    ) -> tuple[dict[str, Any], _Candidate | None]:
    """SLSQP from x0, its end point repaired into the limits: the start's report entry
    and its candidate (None: the end point could not be repaired)."""
    import scipy.optimize  # here, not at import: a simulation never designs (~0.3 s import)

    f0 = prob.fun(x0)
    res = scipy.optimize.minimize(
        prob.fun, x0, jac=prob.dfun, method="SLSQP",
        constraints=[{"type": "ineq", "fun": prob.cons, "jac": prob.dcons}],
        options={"maxiter": int(maxiter), "ftol": 1e-6})
    violation = max(0.0, -float(np.min(prob.cons(res.x))))
    fixed = _repair(prob, dense, *prob.coefficients(res.x))
    entry = {"start": k, "condition_start": math.exp(f0),
             "condition_optimiser": math.exp(prob.fun(res.x)),
             "violation_optimiser": violation, "iterations": int(res.nit),
             "message": str(res.message), "condition": None, "shrink": None}
    if fixed is None:
        return entry, None
    a, b, q0, shrink = fixed
    f = prob.fun(prob.variables(a, b, q0))
    entry.update(condition=math.exp(f), shrink=shrink)
    return entry, (f, a, b, q0, f0, res, shrink)


def optimise_excitation(robot: Robot, *, harmonics: int = 5, period: float = 10.0,
                        samples: int = 100, regressor: str = "masses",
                        position_margin: float = 0.1, speed_fraction: float = 0.8,
                        torque_factor: float = 2.0, torque_fraction: float = 0.8,
                        min_height: float | None = 0.5, q_centre: Any = None,
                        seed: int = 0, starts: int = 3, maxiter: int = 100) -> Excitation:
    """Fourier coefficients (`FourierTrajectory`) that minimise the condition number of
    the stacked regressor (module docstring) over `samples` instants of one period, by
    SLSQP (scipy) from `starts` random starts drawn with `seed` (deterministic).

    Constraints, for all t (positions and speeds by the Fourier amplitude bounds of
    `FourierTrajectory.amplitude_bounds`, so they hold between the samples too) or at the
    samples (torques, height):
    - positions inside the joint ranges shrunk by `position_margin` [rad] at each end;
    - speeds within `speed_fraction` of the axis limits;
    - the rigid-body torque of the model with every mass times `torque_factor` (the
      heaviest controller model the trajectory must stand; the study's x2) within
      `torque_fraction` of the torque limits;
    - the flange origin at least `min_height` [m] above the base frame's origin (the
      floor for a floor-mounted robot; None: no check);
    - starting at rest: qd(0) = qdd(0) = 0 (the last harmonic's coefficients follow).
    The result is verified on 4x denser samples; where the torque or height check fails
    there, the amplitudes are shrunk until it passes (reported in `message`).
    """
    L, period, N = _check_settings(
        regressor=regressor, harmonics=harmonics, period=period, samples=samples,
        position_margin=position_margin, speed_fraction=speed_fraction,
        torque_factor=torque_factor, torque_fraction=torque_fraction, starts=starts,
        maxiter=maxiter)
    t0 = time.perf_counter()
    w = 2.0 * math.pi / period
    limits = (float(position_margin), float(speed_fraction), float(torque_factor),
              float(torque_fraction), min_height)
    prob = _Problem(robot, L, w, N, regressor, *limits)
    centre = _centre(prob, q_centre)
    rng = np.random.default_rng(seed)
    # Verify torques and height between the samples too (4x denser, shifted by half a
    # sample); positions and speeds hold for all t by the amplitude bounds.
    dense = _Problem(robot, L, w, 4 * N, regressor, *limits)
    dense.times = dense.times + 0.5 * (dense.times[1] - dense.times[0])
    best: _Candidate | None = None
    report = []
    for k in range(int(starts)):
        entry, candidate = _optimise_start(prob, dense, _initial(prob, rng, centre), k,
                                           maxiter)
        if candidate is not None and (best is None or candidate[0] < best[0]):
            best = candidate
        report.append(entry)
    if best is None:
        raise ValueError("optimise_excitation: no start reached a trajectory inside the "
                         "limits; loosen the margins or the torque factor, or raise maxiter "
                         f"(starts: {report})")
    _, a, b, q0, f0, res, shrink = best
    traj = FourierTrajectory(a, b, w, q0)
    Q, QD, QDD = fourier_states(a, b, w, q0, prob.times)
    cond = condition_number(stacked_regressor(robot, Q, QD, QDD, regressor=regressor,
                                              columns=prob.columns))
    message = str(res.message) + ("" if shrink > 1.0 - 1e-6 else
                                  f"; amplitudes scaled (down to x{shrink:.4f}) to hold the "
                                  "limits exactly")
    settings = {"robot": robot.name, "dof": robot.dof, "regressor": regressor,
                "harmonics": L, "period": period, "samples": N,
                "position_margin": float(position_margin),
                "speed_fraction": float(speed_fraction), "torque_factor": float(torque_factor),
                "torque_fraction": float(torque_fraction), "min_height": min_height,
                "q_centre": centre.tolist(), "seed": int(seed), "starts": int(starts),
                "maxiter": int(maxiter)}
    return Excitation(traj, cond, math.exp(f0), settings, bool(res.success), message,
                      prob.evaluations, report, time.perf_counter() - t0)
