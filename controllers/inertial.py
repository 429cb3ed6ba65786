"""Full inertial adaptation: all ten inertial parameters of every link, estimated on line and
kept physically consistent at every step, so that the estimated mass matrix stays positive
definite (ACTC's law inverts it). Used by `AdaptiveCTC` and `SlotineLi` with
`estimate="inertial"`; numpy only (the compiled kernel is masses-only).

Parameters. pi_i = [m, h = m c, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] per link, the inertia about
the body origin in body axes (`Robot.inertial_parameters`, payload merged into the last
link), and tau_rigid = Y(q, qd, qdd) pi exactly (`Robot.regressor`; Atkeson, An &
Hollerbach 1986). The linear map pi_i -> J_i = [[Sigma, h], [h^T, m]], Sigma = 1/2 tr(I) 1 - I,
is a bijection onto the symmetric 4x4 matrices, and J_i > 0 (positive definite) is exactly
physical consistency: m > 0 and an inertia about the CoM that is positive definite and obeys
the triangle inequality (Wensing, Kim & Slotine, IEEE RA-L 3(1):60-67, 2018).

Gradient law: the natural adaptation law, the gradient flow of the log-det Bregman
divergence (Lee, Kwon & Park, "A natural adaptive control law for robot manipulators",
IROS 2018; the geometry in Lee, Wensing & Park, IEEE T-RO 36(2):348-365, 2020).
With F(pi) = -sum_i log det J_i, the Lyapunov function's parameter term is the Bregman
divergence sum_i d_F(pi_i || pi_hat_i) / gamma_i instead of 1/2 pi~^T Gamma^-1 pi~, and the
law that makes its derivative cancel the tracking term is
    pi_hat_dot = gamma (grad^2 F(pi_hat))^-1 g,   i.e.   J_dot = gamma J G J,
g the law's usual gradient (ACTC: W^T M_hat^-1 B^T P psi, eq. 5.19; Slotine-Li: -Y^T s) and
G the symmetric 4x4 matrix with tr(G J(d)) = g^T d for every d (`gradient_matrices`).
Why this law and not a projection: in continuous time J stays positive definite by itself
(no projection whose non-expansiveness the proof would need), and it has an exact sampled
counterpart that keeps J > 0 at every step whatever the gain: the step along the geodesic
of the affine-invariant metric (the metric of log det's Hessian),
    J+ = L expm(gamma dt L^T G L) L^T,   J = L L^T (Cholesky),
which agrees with Euler's J + gamma dt J G J to first order and is positive definite by
construction (L invertible, expm of a symmetric matrix positive definite). Two guards keep
floating point from undoing that: a trust region (a step is at most STEP_LIMIT long in the
geodesic distance) and bounds on J relative to the model's, 1e-3 J_0 <= J <= 1e3 J_0
(RATIO_BOUNDS; the analogue of the masses law's bounds, far outside any estimate).
The law's rate scales with the estimate itself (grad^2 F at a J scaled by a is a^-2 times
that at J): along a link's scale the initial rate equals the masses law's with
Gamma_i = gamma_i m_i^2 / 4 (`natural_gains`); near the truth it no longer depends on the
model's wrong masses, so it ends 4x hotter than the masses law at x0.5 and 4x slower at x2
(measured consequences for Slotine-Li: docs/references.md §3).

Least-squares law (ACTC's `adaptation="composite"`): weighted least squares on the torque
prediction error in information form (numerically robust with 10 n parameters and n
equations a sample: the information matrix is always positive definite), forgetting toward
the prior at rate `forgetting` (so the gain stays bounded, P <= P0):
    Lambda <- (1 - f dt) Lambda + f dt Lambda0 + W_r^T W_r,
    b      <- (1 - f dt) b + f dt Lambda0 pi_0 + W_r^T y_r,    pi_ls = Lambda^-1 b,
W_r = R^1/2 Y(q, qd, qdd), y_r = R^1/2 (tau - known(qd, qdd)), then the projection onto
J_i >= eps_i (eigenvalues clipped: the nearest consistent estimate in the Frobenius norm of
J, as PayloadAdaptiveCTC does). Least squares is not a gradient flow, so there is no
Bregman argument to keep; the projection makes every estimate the controller uses
consistent, while the unprojected pi_ls keeps the data's information unbiased.
The prior P0 = Lambda0^-1 per link: standard deviation ls_prior times the link's own scale
along the model's pi_0 (its scale, what a mass error changes: as weak as the masses law's
prior) and `shape_prior` times the scale of each parameter (m, m r, m r^2, r the link's
radius of gyration about its origin) in every other direction: the data must outweigh the
shape prior to move a CoM or an inertia's shape, not just its size. (A tighter shape prior
keeps the thesis cases at the masses-only figures; a weak one lets unexcited directions
wander; a flange payload, a large shape change of the last link, needs PayloadAdaptiveCTC:
docs/references.md §3.)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg

from plant.inertia import check_link_inertia

NP = 10  # inertial parameters per link
# Upper-triangle entries of the inertia in pi's order: Ixx, Ixy, Ixz, Iyy, Iyz, Izz.
_IJ = ((0, 0, 0, 1, 1, 2), (0, 1, 2, 1, 2, 2))
# Least-squares projection margin: J_i >= EIG_MARGIN * (smallest eigenvalue of J_i(pi_0)).
EIG_MARGIN = 1e-3
SHAPE_PRIOR = 0.3
# Natural step: the largest |log eigenvalue| of J^-1 J+ in one sample (a 5 % change).
STEP_LIMIT = 0.05
# Natural law: every generalized eigenvalue of (J_i, J_i(pi_0)) kept in this range, a guard
# against a runaway (a gain above the sampled law's stability limit, or a stuck robot) that
# would otherwise drive J_i to floating-point singularity: 1000x the model's size either
# way, far outside any estimate of the same robot (the thesis cases need 0.5-2).
RATIO_BOUNDS = (1e-3, 1e3)


def pseudo_inertias(pi: Any, out: np.ndarray | None = None) -> np.ndarray:
    """(n, 4, 4): the pseudo-inertia J_i of each link's ten parameters (pi: 10 n)."""
    p = np.asarray(pi, dtype=float).reshape(-1, NP)
    n = p.shape[0]
    J = np.empty((n, 4, 4)) if out is None else out
    inertia = np.empty((n, 3, 3))
    inertia[:, _IJ[0], _IJ[1]] = p[:, 4:10]
    inertia[:, _IJ[1], _IJ[0]] = p[:, 4:10]
    half_tr = 0.5 * (p[:, 4] + p[:, 7] + p[:, 9])
    J[:, :3, :3] = -inertia
    for k in range(3):
        J[:, k, k] += half_tr
    J[:, :3, 3] = p[:, 1:4]
    J[:, 3, :3] = p[:, 1:4]
    J[:, 3, 3] = p[:, 0]
    return J


def parameters_of(J: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The inverse of `pseudo_inertias`: J (n, 4, 4) into out (10 n)."""
    p = out.reshape(-1, NP)
    sigma = 0.5 * (J[:, :3, :3] + np.swapaxes(J[:, :3, :3], 1, 2))
    tr = np.trace(sigma, axis1=1, axis2=2)
    p[:, 0] = J[:, 3, 3]
    p[:, 1:4] = 0.5 * (J[:, :3, 3] + J[:, 3, :3])
    p[:, 4:10] = -sigma[:, _IJ[0], _IJ[1]]
    p[:, 4] += tr
    p[:, 7] += tr
    p[:, 9] += tr
    return out


def gradient_matrices(g: Any, out: np.ndarray | None = None) -> np.ndarray:
    """(n, 4, 4): per link the symmetric G with tr(G J(d)) = g^T d for every d (g: 10 n),
    the gradient g seen as a matrix against pseudo-inertias.

    tr(G J(d)) = tr(G_S (1/2 tr(I) 1 - I)) + 2 G_h . h + G_m m: so G_m = g_m, G_h = g_h / 2,
    and with A the symmetric matrix of g_I (A_jj = g_Ijj, A_jk = g_Ijk / 2, so that
    g_I . I = tr(A I)), A = 1/2 tr(G_S) 1 - G_S, whence G_S = tr(A) 1 - A."""
    gg = np.asarray(g, dtype=float).reshape(-1, NP)
    n = gg.shape[0]
    G = np.empty((n, 4, 4)) if out is None else out
    A = np.empty((n, 3, 3))
    A[:, _IJ[0], _IJ[1]] = 0.5 * gg[:, 4:10]
    A[:, _IJ[1], _IJ[0]] = 0.5 * gg[:, 4:10]
    A[:, (0, 1, 2), (0, 1, 2)] = gg[:, (4, 7, 9)]
    tr = gg[:, 4] + gg[:, 7] + gg[:, 9]
    G[:, :3, :3] = -A
    for k in range(3):
        G[:, k, k] += tr
    G[:, :3, 3] = 0.5 * gg[:, 1:4]
    G[:, 3, :3] = 0.5 * gg[:, 1:4]
    G[:, 3, 3] = gg[:, 0]
    return G


def min_eigenvalues(pi: Any) -> np.ndarray:
    """(n,): the smallest eigenvalue of each link's pseudo-inertia (> 0: consistent)."""
    return np.linalg.eigvalsh(pseudo_inertias(pi))[:, 0]


def consistency_problem(pi: Any, names: list[str] | None = None) -> str | None:
    """None when every link's ten parameters are physically consistent, else what is wrong
    with the first link that is not: the pseudo-inertia's smallest eigenvalue must be > 0
    (Wensing, Kim & Slotine 2018), and, checked independently of J (plant/inertia.py), the
    mass > 0 and the inertia about the CoM positive semi-definite with the triangle
    inequality. The checker the tests run after every update."""
    p = np.asarray(pi, dtype=float).reshape(-1, NP)
    if not np.all(np.isfinite(p)):
        return "the estimate is not finite"
    lows = min_eigenvalues(p)
    for i in range(p.shape[0]):
        label = names[i] if names else f"link {i}"
        if not lows[i] > 0.0:
            return (f"{label}: pseudo-inertia not positive definite (smallest eigenvalue "
                    f"{lows[i]:.3g})")
        m = p[i, 0]
        if not m > 0.0:
            return f"{label}: mass {m} is not > 0"
        c = p[i, 1:4] / m
        inertia_o = np.empty((3, 3))
        inertia_o[_IJ[0], _IJ[1]] = p[i, 4:10]
        inertia_o[_IJ[1], _IJ[0]] = p[i, 4:10]
        # parallel axis: I_com = I_O - m (c.c 1 - c c^T)
        inertia_c = inertia_o - m * (c @ c * np.eye(3) - np.outer(c, c))
        problem = check_link_inertia(m, inertia_c)
        if problem is not None:
            return f"{label}: {problem}"
    return None


def natural_gains(gamma_diag: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """Per-link gains gamma_i of the natural law from the masses law's diagonal Gamma:
    gamma_i = 4 Gamma_i / m_i^2, so that along each link's scale (J = a J_0, where
    grad^2 F = 4 / a^2) the initial rate a_dot equals the masses law's ratio rate
    (m_hat_i / m_i)_dot = Gamma_i / m_i^2 dV/d(m_hat_i / m_i) (module docstring)."""
    return 4.0 * gamma_diag / (masses * masses)


def link_scales(pi0: np.ndarray) -> np.ndarray:
    """(n, 10): the scale of each parameter of each link, m, m r (x3), m r^2 (x6), with r
    the link's radius of gyration about its origin, sqrt(tr Sigma / m)."""
    p = pi0.reshape(-1, NP)
    m = p[:, 0]
    tr_sigma = 0.5 * (p[:, 4] + p[:, 7] + p[:, 9])
    r = np.sqrt(np.maximum(tr_sigma, 0.0) / m)
    r = np.maximum(r, 1e-3)  # a point mass at the origin still gets a length scale
    out = np.empty_like(p)
    out[:, 0] = m
    out[:, 1:4] = (m * r)[:, None]
    out[:, 4:10] = (m * r * r)[:, None]
    return out


class InertialEstimate:
    """The ten-parameter estimate of every link and its two update laws (module
    docstring): `natural_step` (gradient) and `least_squares_step` (composite).

    Reference code in numpy, not a hot loop: each update allocates its temporaries (the
    per-link matrix exponentials, eigendecompositions and Cholesky factors), about 0.2 ms
    a step; it has no native kernel, so these runs are "mixed" under the native engine."""

    def __init__(self, pi0: np.ndarray, who: str) -> None:
        pi0 = np.array(pi0, dtype=float)
        problem = consistency_problem(pi0)
        if problem is not None:
            raise ValueError(f"{who}: the model's inertial parameters are not physically "
                             f"consistent (pseudo-inertia > 0 needed for estimate='inertial'): "
                             f"{problem}")
        self.n = pi0.size // NP
        self.pi0 = pi0
        self.pi = pi0.copy()
        self._J = np.empty((self.n, 4, 4))
        self._G = np.empty((self.n, 4, 4))
        self.min_eigenvalue = math.inf  # smallest eigenvalue of any J_i over every update
        self.updates = 0
        self.limited_steps = 0          # natural steps shortened to STEP_LIMIT
        self.guarded_steps = 0          # natural steps clipped into RATIO_BOUNDS
        self._L0 = np.linalg.cholesky(pseudo_inertias(pi0))
        self._L0inv = np.linalg.inv(self._L0)

    def reset(self) -> None:
        self.pi[:] = self.pi0
        self.min_eigenvalue = math.inf
        self.updates = 0
        self.limited_steps = 0
        self.guarded_steps = 0
        if hasattr(self, "_info0"):
            self._info[:] = self._info0
            self._rhs[:] = self._rhs0

    # ------------------------------------------------------------------ gradient law
    def configure_natural(self, gains: np.ndarray, dt: float) -> None:
        self._cdt = np.asarray(gains, dtype=float) * dt  # gamma_i dt per link

    def natural_step(self, g: np.ndarray) -> None:
        """J_i+ = L expm(gamma_i dt L^T G_i L) L^T (module docstring), then the estimate."""
        J = pseudo_inertias(self.pi, self._J)
        L = np.linalg.cholesky(J)
        G = gradient_matrices(g, self._G)
        S = np.swapaxes(L, 1, 2) @ G @ L
        S *= self._cdt[:, None, None]
        w, V = np.linalg.eigh(S)
        # Trust region: a step longer than STEP_LIMIT (the largest |log eigenvalue| of
        # J^-1 J+) is shortened along the same geodesic; J+ stays > 0 either way, but a
        # runaway gain (the rate grows with the estimate) would otherwise make J+ singular
        # in floating point within a few steps.
        big = np.abs(w).max(axis=1)
        over = big > STEP_LIMIT
        if np.any(over):
            w[over] *= (STEP_LIMIT / big[over])[:, None]
            self.limited_steps += 1
        E = (V * np.exp(w)[:, None, :]) @ np.swapaxes(V, 1, 2)
        J = L @ E @ np.swapaxes(L, 1, 2)
        # the guard: A = L0^-1 J L0^-T, its eigenvalues clipped into RATIO_BOUNDS
        A = self._L0inv @ J @ np.swapaxes(self._L0inv, 1, 2)
        w, V = np.linalg.eigh(A)
        lo, hi = RATIO_BOUNDS
        if w.min() < lo or w.max() > hi:
            np.clip(w, lo, hi, out=w)
            J = self._L0 @ ((V * w[:, None, :]) @ np.swapaxes(V, 1, 2)) @ np.swapaxes(
                self._L0, 1, 2)
            self.guarded_steps += 1
        parameters_of(J, self.pi)
        self._tally()

    # ------------------------------------------------------------------ least squares
    def configure_least_squares(self, sqrt_r: np.ndarray, forgetting: float, ls_prior: float,
                                shape_prior: float, dt: float) -> None:
        """Prior information Lambda0 (module docstring) and the forgetting per sample."""
        n = self.n
        scale = link_scales(self.pi0)
        info0 = np.zeros((NP * n, NP * n))
        shape = np.broadcast_to(np.asarray(shape_prior, dtype=float), (n,))
        for i in range(n):
            shape_prior = shape[i]
            s = scale[i]
            v = self.pi0.reshape(-1, NP)[i] / s   # the model's pi_0, in scaled units
            u = v / np.linalg.norm(v)
            # covariance in scaled units: the scale a of a pi_0 has standard deviation
            # ls_prior (as the masses law's P0 = (ls_prior m_0)^2), every direction across
            # pi_0 shape_prior
            Ps = shape_prior**2 * (np.eye(NP) - np.outer(u, u)) + ls_prior**2 * np.outer(v, v)
            blk = np.linalg.inv(Ps) / np.outer(s, s)
            info0[NP * i:NP * (i + 1), NP * i:NP * (i + 1)] = 0.5 * (blk + blk.T)
        self._info0 = info0
        self._rhs0 = info0 @ self.pi0
        self._info = info0.copy()
        self._rhs = self._rhs0.copy()
        self._sqrt_r = np.asarray(sqrt_r, dtype=float)
        self._keep = 1.0 - float(forgetting) * dt
        self._floor = EIG_MARGIN * min_eigenvalues(self.pi0)
        self._pi_ls = self.pi.copy()
        self._Wr = np.empty((sqrt_r.size, NP * n))

    def least_squares_step(self, Y: np.ndarray, y: np.ndarray) -> None:
        """One information-form step on tau_rigid = Y pi (y: the measured rigid-body torque),
        then the projection onto J_i >= eps_i."""
        Wr = self._Wr
        np.multiply(self._sqrt_r[:, None], Y, out=Wr)
        keep = self._keep
        self._info *= keep
        self._info += (1.0 - keep) * self._info0
        self._info += Wr.T @ Wr
        self._rhs *= keep
        self._rhs += (1.0 - keep) * self._rhs0
        self._rhs += Wr.T @ (self._sqrt_r * y)
        factor = scipy.linalg.cho_factor(self._info, check_finite=False)
        self._pi_ls[:] = scipy.linalg.cho_solve(factor, self._rhs, check_finite=False)
        J = pseudo_inertias(self._pi_ls, self._J)
        w, V = np.linalg.eigh(J)
        low = w[:, 0] < self._floor
        if np.any(low):
            w = np.maximum(w, self._floor[:, None])
            J = (V * w[:, None, :]) @ np.swapaxes(V, 1, 2)
        parameters_of(J, self.pi)
        self._tally()

    def _tally(self) -> None:
        low = float(np.linalg.eigvalsh(pseudo_inertias(self.pi, self._J))[:, 0].min())
        self.min_eigenvalue = min(self.min_eigenvalue, low)
        self.updates += 1
