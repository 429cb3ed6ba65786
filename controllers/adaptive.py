"""Adaptive computed-torque control (thesis chapter 5; Craig, Hsu & Sastry 1987) and
the Slotine-Li adaptive controller (Slotine & Li 1987), both estimating link masses.

By default (`estimate="masses"`) both use the masses-only regressor of the SOA core:
with each link's inertia scaling with its mass and its CoM fixed, tau_rigid =
W(q, qd, qdd) m exactly (gravity included), m = the link masses (then the payload mass,
when the model has a payload).
The thesis's eq. 5.27, W = tau phi#, is rank one and not a regressor (docs/references.md §3); the
update laws here use the true W.

Discrete time: the estimates are integrated by explicit Euler at the block's
`sample_time` (default 1 ms, the thesis's 1 kHz), projected onto [m_min, m_max] after
each step; `sampled_gain_limit` gives the largest stable gradient gain of that update.
ACTC's composite option adds a least-squares step on the torque prediction error (the
recommended default); `PayloadAdaptiveCTC` estimates a flange payload's ten parameters.
`estimate="inertial"` (ACTC and Slotine-Li) adapts all ten inertial parameters of every link,
physically consistent at every step (controllers/inertial.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.linalg

from plant.robot import Robot

from ._ports import BlockBase, Port, as_vector, finite, tracking_inputs

try:  # the compiled step of AdaptiveCTC (controllers/cpp/adaptive_native.cpp)
    from . import _adaptive_native
except ImportError:  # pragma: no cover - a build without it runs the numpy reference
    _adaptive_native = None
from .ctc import pd_gains
from .inertial import NP, SHAPE_PRIOR, InertialEstimate, natural_gains

THESIS_GAMMA = 500.0  # thesis §6.5: Gamma = 500 I
ADAPTATIONS = ("gradient", "composite")
ESTIMATES = ("masses", "inertial")
# Defaults of the composite law (docs/references.md §3): a weak prior (the data outweigh it
# within the first tenth of a second, so the model's own wrong masses do not set the rate)
# and bounded-gain forgetting with a 10 s memory.
COMPOSITE_PRIOR = 1000.0
COMPOSITE_FORGETTING = 0.1


def lyapunov_P(kp: Any, kv: Any, Q: Any = None, dof: int | None = None) -> np.ndarray:
    """P of A^T P + P A = -Q (eq. 5.16/5.36), A = [[0, I], [-K_p, -K_v]] (eq. 5.32).

    Default Q = diag(k_p/2 I, (k_v - 1/2) I): eq. 5.33 with its sign typo corrected
    (it prints k_v + 1/2; docs/references.md §3), for which P is the thesis's closed form eq. 5.29,
    P = 1/4 [[(2 k_p + k_v) I, I], [I, 2 I]]. Solved numerically, so any SPD Q works.
    """
    kp_v, kv_v = pd_gains(kp, kv, dof, "lyapunov_P")
    n = kp_v.size
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -np.diag(kp_v)
    A[n:, n:] = -np.diag(kv_v)
    if Q is None:
        if np.any(kv_v <= 0.5):
            raise ValueError(
                f"default Q = diag(kp/2, kv - 1/2) needs kv > 1/2, got kv = {kv_v.tolist()}; "
                f"pass Q explicitly"
            )
        Qm = np.diag(np.concatenate([0.5 * kp_v, kv_v - 0.5]))
    else:
        Qm = np.array(Q, dtype=float)
        if Qm.shape != (2 * n, 2 * n) or not np.all(np.isfinite(Qm)):
            raise ValueError(f"Q must be a finite ({2 * n}, {2 * n}) matrix, got {Qm.shape}")
        if not np.allclose(Qm, Qm.T) or np.linalg.eigvalsh(Qm)[0] <= 0.0:
            raise ValueError("Q must be symmetric positive definite")
    # scipy solves A X + X A^H = Q; with A -> A^T and Q -> -Q this is A^T P + P A = -Q.
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -Qm)
    P = 0.5 * (P + P.T)
    if np.linalg.eigvalsh(P)[0] <= 0.0:
        raise ValueError("the Lyapunov solution P is not positive definite")
    return P


def _gamma(gamma: Any, r: int, who: str, allow_zero: bool = False
           ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(diagonal, None) or (None, matrix) for an SPD adaptation gain Gamma (eq. 5.11);
    with `allow_zero`, gamma = 0 (no gradient term) is accepted too."""
    g = np.array(gamma, dtype=float)
    if allow_zero and g.ndim == 0 and float(g) == 0.0:
        return np.zeros(r), None
    if not np.all(np.isfinite(g)):
        raise ValueError(f"{who}: gamma is not finite: {g.tolist()}")
    if g.ndim == 0:
        g = np.full(r, float(g))
    if g.ndim == 1:
        if g.size != r:
            raise ValueError(f"{who}: gamma needs {r} entries (one per estimate), got {g.size}")
        bad = np.flatnonzero(g <= 0.0)
        if bad.size:
            raise ValueError(f"{who}: Gamma must be positive definite; gamma[{bad[0]}] = "
                             f"{g[bad[0]]}")
        return g, None
    if g.shape != (r, r):
        raise ValueError(f"{who}: gamma must be a scalar, ({r},) or ({r}, {r}), got {g.shape}")
    if not np.allclose(g, g.T):
        raise ValueError(f"{who}: Gamma must be symmetric")
    lo = np.linalg.eigvalsh(g)[0]
    if lo <= 0.0:
        raise ValueError(f"{who}: Gamma must be positive definite (smallest eigenvalue {lo})")
    return None, g


def slotine_li_regressor(model: Robot, q: Any, qd: Any, qd_r: Any, qdd_r: Any) -> np.ndarray:
    """Y with Y m = M(q) qdd_r + C(q, qd) qd_r + g(q) (Christoffel C, rigid body only),
    from two masses-only regressor calls (see `SlotineLi`)."""
    qd, qd_r, qdd_r = (np.asarray(x, dtype=float) for x in (qd, qd_r, qdd_r))
    k = 1.0 / (2.0 * math.sqrt(2.0))
    Y = 2.0 * model.mass_regressor(q, k * (qd + qd_r), 0.5 * qdd_r)
    Y -= model.mass_regressor(q, 0.5 * (qd - qd_r), np.zeros_like(qd))
    return Y


def _check_sample_time(sample_time: float, name: str) -> None:
    if not float(sample_time) > 0.0:
        raise ValueError(f"{name}: the Euler update needs sample_time > 0, got {sample_time}")


def _adaptive_ports(n: int, r: int, *, measured_qdd: bool, inertial: bool = False
                    ) -> tuple[tuple[Port, ...], tuple[Port, ...]]:
    """Ports of an adaptive controller: reference and measured state in (and the measured
    acceleration, read by update only, for ACTC), torque and estimates out (with
    `inertial`, the ten parameters of every link too)."""
    ins = tracking_inputs(n)
    if measured_qdd:
        ins += (Port("qdd", n, (), "rad/s^2", "measured accelerations (read by update only)"),)
    outs = (
        Port("tau", n, ("q_d", "qd_d", "qdd_d", "q", "qd"), "N m", "joint torques"),
        Port("m_hat", r, (), "kg", "mass estimates (links, then payload if adapted)"),
    )
    if inertial:
        outs += (Port("inertial_hat", NP * n, (), "kg, kg m, kg m^2",
                      "per link [m, m c, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] about the body origin, "
                      "body axes (payload merged into the last link)"),)
    return ins, outs


def _check_estimate(estimate: str, name: str) -> bool:
    """True for estimate="inertial"; refuses anything but the two choices."""
    if estimate not in ESTIMATES:
        raise ValueError(f"{name}: estimate = {estimate!r}; allowed: {', '.join(ESTIMATES)}")
    return estimate == "inertial"


class _MassEstimator(BlockBase):
    """Shared parameter handling: estimates, bounds, gain, projection, sigma-modification."""

    _inertial: InertialEstimate | None = None  # estimate="inertial"

    def _init_inertial(self, model: Robot, gamma: Any, m_min: Any, m_max: Any, sigma: float,
                       adapt_payload: bool, name: str, allow_zero_gamma: bool = False) -> None:
        """estimate="inertial": the ten parameters of every link (controllers/inertial.py).
        Physical consistency (every pseudo-inertia > 0) replaces the mass bounds; the
        natural gradient gain comes from the masses law's diagonal Gamma (`natural_gains`)."""
        if not isinstance(model, Robot):
            raise ValueError(f"{name}: model must be a plant.Robot, got {type(model).__name__}")
        if m_min is not None or m_max is not None:
            raise ValueError(f"{name}: m_min / m_max are not used with estimate='inertial' "
                             f"(every link's pseudo-inertia kept > 0 replaces the bounds); "
                             f"pass None")
        if float(sigma) != 0.0:
            raise ValueError(f"{name}: sigma-modification is not supported with "
                             f"estimate='inertial' (got sigma = {sigma}); use sigma = 0")
        if adapt_payload:
            raise ValueError(f"{name}: adapt_payload is not used with estimate='inertial': the "
                             f"last link's ten parameters include the payload")
        n = model.dof
        self._gdiag, self._gmat = _gamma(gamma, n, name, allow_zero_gamma)
        if self._gmat is not None:
            raise ValueError(f"{name}: estimate='inertial' takes a scalar or per-link gamma "
                             f"(one gain per link's ten parameters), not a matrix")
        self._inertial = InertialEstimate(model.inertial_parameters, name)
        self.model = model
        self.dof, self._r, self._c = n, n, NP * n
        self._theta = self._inertial.pi             # the same array: updated in place
        self._th_r = self._theta[::NP]              # view: the link masses
        self._theta0 = self._inertial.pi0[::NP].copy()
        self._lo = self._hi = None
        self._sigma = 0.0
        self._W = np.empty((n, NP * n))
        self._WTr = self._W.T
        self._init_known_terms(model)
        self._mreg = model.regressor
        self._gnat = natural_gains(self._gdiag, self._theta0)

    def _init_estimator(self, model: Robot, gamma: Any, m_min: Any, m_max: Any, sigma: float,
                        adapt_payload: bool, name: str, allow_zero_gamma: bool = False) -> None:
        if not isinstance(model, Robot):
            raise ValueError(f"{name}: model must be a plant.Robot, got {type(model).__name__}")
        n = model.dof
        theta0 = model.mass_parameters
        c = theta0.size
        has_payload = c == n + 1
        if adapt_payload and not has_payload:
            raise ValueError(f"{name}: adapt_payload needs a model with a payload "
                             f"(Robot.with_payload(mass, ...) with mass > 0)")
        r = n + (1 if adapt_payload else 0)
        bad = np.flatnonzero(theta0[:r] <= 0.0)
        if bad.size:
            raise ValueError(f"{name}: link {bad[0]} of the model has mass {theta0[bad[0]]}; "
                             f"every adapted mass must start > 0")
        lo = as_vector(m_min, r, f"{name}: m_min")
        hi = as_vector(m_max, r, f"{name}: m_max", allow_inf=True)
        for k in range(r):
            if lo[k] <= 0.0:
                raise ValueError(
                    f"{name}: m_min[{k}] = {lo[k]} must be > 0 (keeps M_hat positive definite)"
                )
            if lo[k] > hi[k]:
                raise ValueError(f"{name}: m_min[{k}] = {lo[k]} > m_max[{k}] = {hi[k]}")
            if not lo[k] <= theta0[k] <= hi[k]:
                raise ValueError(f"{name}: the model's mass parameter {k} = {theta0[k]:.6g} is "
                                 f"outside [m_min, m_max] = [{lo[k]:.6g}, {hi[k]:.6g}]")
        sigma = float(sigma)
        if not (math.isfinite(sigma) and sigma >= 0.0):
            raise ValueError(f"{name}: sigma must be finite and >= 0, got {sigma}")
        self._gdiag, self._gmat = _gamma(gamma, r, name, allow_zero_gamma)
        self.model = model
        self.dof, self._r, self._c = n, r, c
        self._theta0 = theta0
        self._theta = theta0.copy()
        self._th_r = self._theta[:r]            # view: the adapted entries
        self._lo, self._hi, self._sigma = lo, hi, sigma
        self._rate = np.empty(r)
        self._tmp_r = np.empty(r)
        self._W = np.empty((n, c))
        self._WTr = self._W.T[:r]               # view: W^T rows of the adapted entries
        self._init_known_terms(model)
        self._mreg = model.mass_regressor

    @staticmethod
    def gamma_scaled(nominal_masses: Any, gamma: float = 5.0) -> np.ndarray:
        """Per-parameter gains Gamma_i = gamma m_i^2 (docs/references.md §3): the estimate of link i
        then moves its mass *ratio* m_hat_i / m_i at a rate independent of m_i, instead
        of ~1/m_i^2 with a scalar Gamma (8000x between the IRB 6620's column and flange).
        gamma ~ 3-10 suits 1 kHz. Returns the diagonal."""
        m = as_vector(nominal_masses, None, "gamma_scaled: nominal_masses")
        if np.any(m <= 0.0) or not (math.isfinite(gamma) and gamma > 0.0):
            raise ValueError("gamma_scaled: masses and gamma must be > 0")
        return gamma * m * m

    def _init_known_terms(self, model: Robot) -> None:
        """The model's armature and friction, which `_known_terms` adds as known (the
        regressor leaves them out), and its workspace."""
        visc, coul = model.friction
        self._arm = model.armature
        self._visc, self._coul = visc, coul
        self._known = bool(np.any(self._arm) or np.any(visc) or np.any(coul))
        self._sgn = np.empty(model.dof)

    def _known_terms(self, tau: np.ndarray, qd: np.ndarray, acc: np.ndarray) -> None:
        """Add what the mass regressor leaves out: armature * acc + viscous qd +
        coulomb sign(qd), taken from the model as known."""
        np.sign(qd, out=self._sgn)
        self._sgn *= self._coul
        tau += self._sgn
        np.multiply(self._visc, qd, out=self._sgn)
        tau += self._sgn
        np.multiply(self._arm, acc, out=self._sgn)
        tau += self._sgn

    def _prepare_gains(self) -> None:
        """Fold the Euler step into the gains once (after sample_time is known)."""
        dt = self.sample_time
        self._gdt = None if self._gdiag is None else self._gdiag * dt
        self._gmdt = None if self._gmat is None else self._gmat * dt
        self._sdt = self._sigma * dt
        self._th0r = self._theta0[: self._r].copy()

    def _publish(self, t: float) -> Mapping[str, np.ndarray]:
        """The outputs of instant t, the torque already in its buffer: the estimates copied
        into their output buffers and t noted (update() at t then reuses this instant's
        regressor)."""
        self._t_cache = t
        self._mhat[:] = self._th_r
        if self._inertial is not None:
            self._pihat[:] = self._theta
        return self._out

    def _step_estimates(self, g: np.ndarray) -> None:
        """theta += dt (Gamma g - sigma (theta - theta0)), then projection onto
        [m_min, m_max] (explicit Euler at the sample time)."""
        rate, th = self._rate, self._th_r
        if self._gdt is not None:
            np.multiply(self._gdt, g, out=rate)
        else:
            np.dot(self._gmdt, g, out=rate)
        if self._sdt > 0.0:
            # sigma-modification: leak toward the model's values, bounding drift
            np.subtract(th, self._th0r, out=self._tmp_r)
            self._tmp_r *= self._sdt
            rate -= self._tmp_r
        th += rate
        np.maximum(th, self._lo, out=th)
        np.minimum(th, self._hi, out=th)

    def _init_least_squares(self, model: Robot, forgetting: float, ls_prior: float,
                            torque_scale: Any, name: str) -> None:
        """The least-squares prediction-error step of the composite law (see the class
        docstring): torque weights R = diag(1 / tau_ref^2), initial gain
        P0 = diag((ls_prior m_0)^2), bounded-gain forgetting rate `forgetting` [1/s]."""
        n, r = self.dof, self._r
        forgetting, ls_prior = float(forgetting), float(ls_prior)
        if not (math.isfinite(forgetting) and forgetting >= 0.0):
            raise ValueError(f"{name}: forgetting must be finite and >= 0 [1/s], got "
                             f"{forgetting}")
        if not (math.isfinite(ls_prior) and ls_prior > 0.0):
            raise ValueError(f"{name}: ls_prior must be finite and > 0, got {ls_prior}")
        if torque_scale is None:
            lim = model.joint_limits.torque
            torque_scale = lim if np.all(np.isfinite(lim)) else np.ones(n)
        ref = as_vector(torque_scale, n, f"{name}: torque_scale")
        if np.any(ref <= 0.0):
            raise ValueError(f"{name}: torque_scale must be > 0, got {ref.tolist()}")
        self._sqrt_r = 1.0 / ref
        self._Pls0 = np.diag((ls_prior * self._theta0[:r]) ** 2)
        self._Pls = self._Pls0.copy()
        self._trace_max = float(np.trace(self._Pls0))
        self._fdt = forgetting * self.sample_time
        self._eps = np.empty(n)
        self.parameters.update({"adaptation": "composite", "forgetting": forgetting,
                                "ls_prior": ls_prior, "torque_scale": ref.copy()})

    _kernel: Any = None

    @property
    def estimates(self) -> np.ndarray:
        """The current mass estimates (links, then payload when adapted; with
        estimate="inertial" the links' masses, the last one with the payload's)."""
        if self._kernel is not None:
            return self._kernel.theta()[: self._r]
        return self._th_r.copy()

    @property
    def inertial_estimates(self) -> np.ndarray | None:
        """estimate="inertial": the ten parameters of every link (10 n, the order of
        `Robot.inertial_parameters`); None for the masses estimate."""
        return None if self._inertial is None else self._inertial.pi.copy()

    @property
    def min_pseudo_inertia_eigenvalue(self) -> float | None:
        """estimate="inertial": the smallest eigenvalue of any link's pseudo-inertia over
        every update since the reset (> 0: consistent at every step); None otherwise."""
        return None if self._inertial is None else self._inertial.min_eigenvalue

    def reset(self, t0: float) -> None:
        self._t_cache = math.nan
        if self._inertial is not None:
            self._inertial.reset()
            return
        self._theta[:] = self._theta0
        if self._kernel is not None:
            self._kernel.reset()


class AdaptiveCTC(_MassEstimator):
    """Adaptive computed-torque control, eqs. 5.24-5.36 (Craig, Hsu & Sastry 1987).

    Torque (eq. 5.24, masses replaced by their estimates; exact for the masses-only
    regressor):  u = qdd_d + K_v e_dot + K_p e,  tau = W(q, qd, u) m_hat (+ the model's
    armature and friction as known terms) = M_hat(q) u + C_hat(q, qd).

    Update (eq. 5.19, sign as printed, e = q_d - q):
        m_hat_dot = Gamma W(q, qd, qdd)^T M_hat(q)^-1 B^T P psi - sigma (m_hat - m_0),
    psi = [e; e_dot], B^T P psi = P21 e + P22 e_dot, P from the Lyapunov equation (see
    `lyapunov_P`), W the true masses-only regressor at the measured acceleration qdd.

    The block's input `qdd` is the plant's measured acceleration. tau does not read it
    (no direct feedthrough, so no algebraic loop through the plant's qdd output, which
    depends directly on tau); only `update` does. Wire the plant's qdd output to it:
    depending on the master's order it is the acceleration of the current sample or,
    with a Jacobi master or an FMU that reports qdd of the previous step, one sample
    old — a delay the 1 kHz update tolerates (docs/references.md §3).

    M_hat(q) = sum_i (m_hat_i / m_i) M_i(q) with M_i the mass matrix of the model with
    only link i (or the payload) present, one O(n) core call each at construction-built
    models; m_min > 0 keeps it positive definite: every M_i is positive semidefinite
    and M_hat >= min_i(m_hat_i / m_i) M(q) > 0 with M(q) the model's own mass matrix.

    Gamma: a scalar (thesis: `THESIS_GAMMA` = 500, Gamma = 500 I), a diagonal vector
    or an SPD matrix. Above `sampled_gain_limit` the sampled (Euler) update is unstable.

    `adaptation="composite"` (the recommended default of the study, docs/references.md
    §3; Slotine & Li 1989): after the gradient step above (skipped with gamma = 0, the
    recommended setting), one recursive least-squares step on the prediction error of the
    torque just applied, eps = tau - W(q, qd, qdd) m_hat - known(qd, qdd), weighted by
    R = diag(1 / torque_scale^2) (default: the model's torque limits):
        K = P W_r^T (I + W_r P W_r^T)^-1,  m_hat += K R^1/2 eps,  P -= K W_r P,
    then P *= 1 + lambda dt, lambda = forgetting (1 - tr P / tr P0) >= 0 (bounded-gain
    forgetting), P0 = diag((ls_prior m_0)^2), and the projection. The data set P, so the
    rate does not depend on the model's own masses or on the excitation's scale.

    `native=True` (default) runs each step as one compiled call
    (controllers/cpp/adaptive_native.cpp, the same law on the same core); `native=False`
    runs the numpy code below, the readable reference the compiled step is tested against
    (tests/test_controllers_native.py).
    Start the plant on the trajectory (qd(0) = qd_d(0)): a velocity error at t = 0
    kicks the estimates (docs/references.md §3).

    `estimate="inertial"` (controllers/inertial.py; numpy only, `native` does not apply):
    all ten inertial parameters of every link, pi_hat, starting from the model's (a model
    scaled x f scales all ten), tau = Y(q, qd, u) pi_hat (+ known terms), every link's
    pseudo-inertia kept > 0 at every step, so M_hat(q) = sum of positive-definite link
    inertias is positive definite too. m_min, m_max must be None (consistency replaces the
    bounds), sigma 0, no adapt_payload (the last link's ten parameters hold the payload).
    Supported: `adaptation="gradient"` (the natural adaptation law, the Euler step replaced
    by the geodesic step that keeps J > 0; gains gamma_i = 4 Gamma_i / m_i^2 from a scalar or
    per-link gamma, `natural_gains`; M_hat(q) is formed from n + 1 regressor calls and
    factored), and `adaptation="composite"` with gamma = 0 (information-form least squares
    with forgetting, `ls_prior` along each link's scale and `shape_prior` across it, then
    the projection onto J_i >= eps_i). Composite with gamma > 0 is refused: the
    information-form estimate Lambda^-1 b would discard the gradient step.
    """

    def __init__(self, model: Robot, kp: Any, kv: Any, gamma: Any, m_min: Any, m_max: Any,
                 sigma: float = 0.0, adapt_payload: bool = False, *, Q: Any = None,
                 adaptation: str = "gradient", forgetting: float = COMPOSITE_FORGETTING,
                 ls_prior: float = COMPOSITE_PRIOR, torque_scale: Any = None,
                 sample_time: float = 1e-3, native: bool = True, estimate: str = "masses",
                 shape_prior: float = SHAPE_PRIOR, name: str = "actc") -> None:
        n = model.dof if isinstance(model, Robot) else None
        self.kp, self.kv = pd_gains(kp, kv, n, name)
        if adaptation not in ADAPTATIONS:
            raise ValueError(f"{name}: adaptation = {adaptation!r}; allowed: "
                             f"{', '.join(ADAPTATIONS)}")
        composite = adaptation == "composite"
        inertial = _check_estimate(estimate, name)
        if inertial:
            if composite and not (np.ndim(gamma) == 0 and float(gamma) == 0.0):
                raise ValueError(
                    f"{name}: estimate='inertial' with adaptation='composite' needs gamma = 0 "
                    f"(least squares alone; got gamma = {gamma}): its information-form "
                    f"estimate would discard a gradient step. For a gradient law use "
                    f"adaptation='gradient'")
            self._init_inertial(model, gamma, m_min, m_max, sigma, adapt_payload, name,
                                allow_zero_gamma=composite)
        else:
            self._init_estimator(model, gamma, m_min, m_max, sigma, adapt_payload, name,
                                 allow_zero_gamma=composite)
        _check_sample_time(sample_time, name)
        self.adaptation = adaptation
        self.estimate = estimate
        self.P = lyapunov_P(self.kp, self.kv, Q)
        self._P21 = np.ascontiguousarray(self.P[n:, :n])
        self._P22 = np.ascontiguousarray(self.P[n:, n:])
        ins, outs = _adaptive_ports(n, self._r, measured_qdd=True, inertial=inertial)
        self._init_block(name, ins, outs, sample_time, {
            "kp": self.kp.copy(), "kv": self.kv.copy(), "gamma": gamma,
            "m_min": None if self._lo is None else self._lo.copy(),
            "m_max": None if self._hi is None else self._hi.copy(), "sigma": self._sigma,
            "adapt_payload": adapt_payload,
            "P": self.P.copy(), "model": model.name, "model_masses": self._theta0.copy(),
        })
        self._tau, self._mhat = self._out["tau"], self._out["m_hat"]
        # psi = [e; e_dot] (eq. 5.8) and G psi = [K_p e + K_v e_dot; P21 e + P22 e_dot]
        self._psi = np.empty(2 * n)
        self._e, self._ed = self._psi[:n], self._psi[n:]
        self._G = np.block([[np.diag(self.kp), np.diag(self.kv)], [self._P21, self._P22]])
        self._lin = np.empty(2 * n)
        self._u, self._bview = self._lin[:n], self._lin[n:]
        self._shape_n = (n,)
        self._Wu = np.empty((n, self._c))
        # M_hat(q)^-1 b in one O(n) core call with the link inertias scaled by
        # m_hat_i / m_i (Robot.mass_solve): M_hat is never formed or factored.
        self._msolve = model._core.mass_solve
        self._wcol = np.empty(self._c)
        self._inv_m0 = 1.0 / self._theta0
        self._y = np.empty(n)
        self._g = np.empty(self._r)
        self._prepare_gains()
        self._tracking = not (self._gdiag is not None and not np.any(self._gdiag))
        if inertial:
            self._init_inertial_ctc(composite, forgetting, ls_prior, shape_prior, torque_scale,
                                    name)
            self.reset(0.0)
            return
        if composite:
            self._init_least_squares(model, forgetting, ls_prior, torque_scale, name)
        if native and _adaptive_native is not None:
            # The same law compiled (tests/test_controllers_native.py checks they agree).
            gain = self._gdt if self._gdt is not None else self._gmdt
            self._kernel = _adaptive_native.ActcKernel(
                model.description(), self.kp, self.kv, self._P21, self._P22, gain, self._lo,
                self._hi, self._sdt, self._theta0, self._r)
            if composite:
                self._kernel.configure_ls(self._sqrt_r, np.diag(self._Pls0).copy(),
                                          self._fdt, self._tracking)
        self.parameters["native"] = self._kernel is not None
        self.reset(0.0)

    def _init_inertial_ctc(self, composite: bool, forgetting: float, ls_prior: float,
                           shape_prior: float, torque_scale: Any, name: str) -> None:
        """Workspaces and laws of estimate="inertial" (see the class docstring)."""
        n = self.dof
        self._pihat = self._out["inertial_hat"]
        self._g = np.empty(NP * n)
        self._Mhat = np.empty((n, n))
        self._Yq = np.empty((n, NP * n))
        self._unit = np.zeros(n)
        self._grav = np.empty(n)
        self._zero_n = np.zeros(n)
        self._eps = np.empty(n)
        self.parameters.update({"estimate": "inertial", "native": False,
                                "gamma_natural": self._gnat.copy()})
        est = self._inertial
        est.configure_natural(self._gnat, self.sample_time)
        if composite:
            self._init_least_squares(self.model, forgetting, ls_prior, torque_scale, name)
            shape = as_vector(shape_prior, self.dof, f"{name}: shape_prior")
            if np.any(shape <= 0.0):
                raise ValueError(f"{name}: shape_prior must be > 0, got {shape.tolist()}")
            est.configure_least_squares(self._sqrt_r, float(forgetting), float(ls_prior),
                                        shape, self.sample_time)
            self.parameters["shape_prior"] = shape.copy()

    def _mass_matrix_hat(self, q: np.ndarray) -> np.ndarray:
        """M_hat(q) of the ten-parameter estimate (armature on the diagonal): column j is
        Y(q, 0, e_j) pi_hat - Y(q, 0, 0) pi_hat (n + 1 regressor calls)."""
        Y, pi, unit, M = self._Yq, self._theta, self._unit, self._Mhat
        unit.fill(0.0)
        self._mreg(q, unit, unit, Y)
        np.dot(Y, pi, out=self._grav)
        for j in range(self.dof):
            unit[j] = 1.0
            self._mreg(q, self._zero_n, unit, Y)
            unit[j] = 0.0
            np.dot(Y, pi, out=M[j])                     # row j = column j: symmetric
            M[j] -= self._grav
        M[np.diag_indices_from(M)] += self._arm
        return M

    def _update_inertial(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        if t != self._t_cache:  # psi and tau of this instant come from outputs()
            self.outputs(t, inputs)
        try:
            q, qd, qdd = inputs["q"], inputs["qd"], inputs["qdd"]
            if qdd.shape != self._shape_n:
                self._fail(inputs)
            self._mreg(q, qd, qdd, self._W)              # true Y at the measured qdd
            if self._tracking:
                # g = Y^T M_hat(q)^-1 B^T P psi (eq. 5.19 with the full regressor)
                M = self._mass_matrix_hat(q)
                y = scipy.linalg.solve(M, self._bview, assume_a="pos")
                np.dot(self._WTr, y, out=self._g)
                self._inertial.natural_step(self._g)
            if self.adaptation == "composite":
                eps = self._eps                           # measured rigid-body torque
                eps[:] = self._tau
                if self._known:
                    np.negative(eps, out=eps)
                    self._known_terms(eps, qd, qdd)
                    np.negative(eps, out=eps)
                self._inertial.least_squares_step(self._W, eps)
        except (KeyError, AttributeError, TypeError, ValueError,
                np.linalg.LinAlgError) as exc:
            self._fail(inputs, exc)

    def _least_squares_step(self, qd: np.ndarray, qdd: np.ndarray) -> None:
        """One recursive least-squares step on the torque prediction error of this
        instant (Slotine & Li 1989, bounded-gain forgetting), then the projection."""
        eps = self._eps
        np.dot(self._W, self._theta, out=eps)            # predicted: W(q, qd, qdd) theta
        if self._known:
            self._known_terms(eps, qd, qdd)              # + armature qdd + friction(qd)
        np.subtract(self._tau, eps, out=eps)             # applied - predicted
        eps *= self._sqrt_r
        Wr = self._sqrt_r[:, None] * self._W[:, : self._r]
        PWt = self._Pls @ Wr.T
        S = Wr @ PWt
        S[np.diag_indices_from(S)] += 1.0
        K = scipy.linalg.solve(S, PWt.T, assume_a="pos").T
        th = self._th_r
        th += K @ eps
        self._Pls -= K @ PWt.T
        self._Pls = 0.5 * (self._Pls + self._Pls.T)
        lam = self._fdt * (1.0 - np.trace(self._Pls) / self._trace_max)
        if lam > 0.0:
            self._Pls *= 1.0 + lam
        np.maximum(th, self._lo, out=th)
        np.minimum(th, self._hi, out=th)

    @property
    def gain(self) -> np.ndarray | None:
        """The least-squares gain P of the composite law (None for the gradient law; with
        estimate="inertial" the inverse of the information matrix)."""
        if self.adaptation != "composite":
            return None
        if self._inertial is not None:
            return np.linalg.inv(self._inertial._info)
        return self._kernel.gain() if self._kernel is not None else self._Pls.copy()

    def reset(self, t0: float) -> None:
        super().reset(t0)
        if getattr(self, "adaptation", "gradient") == "composite" and self._inertial is None:
            self._Pls = self._Pls0.copy()

    gamma_thesis = THESIS_GAMMA

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        if self._kernel is not None:
            try:
                self._check_shapes(inputs)
                self._kernel.outputs(inputs["q_d"], inputs["qd_d"], inputs["qdd_d"],
                                     inputs["q"], inputs["qd"], self._tau, self._mhat)
            except (KeyError, AttributeError, TypeError, ValueError) as exc:
                self._fail(inputs, exc)
            self._t_cache = t
            return self._out
        u, tau = self._u, self._tau
        try:
            self._check_shapes(inputs)
            q, qd = inputs["q"], inputs["qd"]
            np.subtract(inputs["q_d"], q, out=self._e)
            np.subtract(inputs["qd_d"], qd, out=self._ed)
            # one product gives [K_p e + K_v e_dot; B^T P psi] (eqs. 5.24 and 5.19)
            np.dot(self._G, self._psi, out=self._lin)
            u += inputs["qdd_d"]                         # u = qdd_d + K_v e' + K_p e
            self._mreg(q, qd, u, self._Wu)               # checks q, qd, u in C++
            np.dot(self._Wu, self._theta, out=tau)       # = M_hat u + C_hat
            if self._known:
                self._known_terms(tau, qd, u)
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        return self._publish(t)

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        if self._inertial is not None:
            self._update_inertial(t, inputs)
            return
        if self._kernel is not None:
            if t != self._t_cache:  # psi of this instant comes from outputs()
                self.outputs(t, inputs)
            try:
                self._kernel.update(inputs["q"], inputs["qd"], inputs["qdd"])
            except (KeyError, AttributeError, TypeError, ValueError) as exc:
                self._fail(inputs, exc)
            return
        if self.adaptation == "composite" and t != self._t_cache:
            self.outputs(t, inputs)  # the prediction error needs this instant's torque
        try:
            q, qd, qdd = inputs["q"], inputs["qd"], inputs["qdd"]
            if t != self._t_cache:
                # not preceded by outputs() at this t: check and form psi here
                self._check_shapes(inputs)
                np.subtract(inputs["q_d"], q, out=self._e)
                np.subtract(inputs["qd_d"], qd, out=self._ed)
                np.dot(self._G, self._psi, out=self._lin)
                if self.validate_inputs and not finite(self._lin):
                    self._fail(inputs)
            elif qdd.shape != self._shape_n:
                self._fail(inputs)
            self._mreg(q, qd, qdd, self._W)              # true W at the measured qdd
            if self._tracking:
                # y = M_hat(q)^-1 B^T P psi, M_hat = sum_i (m_hat_i / m_i) M_i(q) + armature
                w = self._wcol
                np.multiply(self._theta, self._inv_m0, out=w)
                y = self._msolve(q, self._bview, w, self._y)
                np.dot(self._WTr, y, out=self._g)        # W^T M_hat^-1 B^T P psi
            else:
                self._g.fill(0.0)
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        self._step_estimates(self._g)
        if self.adaptation == "composite":
            self._least_squares_step(qd, qdd)


class SlotineLi(_MassEstimator):
    """Slotine-Li adaptive control (Slotine & Li 1987): needs no measured acceleration.

    With q~ = q - q_d:  s = q~_dot + Lambda q~,  qd_r = qd_d - Lambda q~,
    qdd_r = qdd_d - Lambda q~_dot;
        tau = Y(q, qd, qd_r, qdd_r) m_hat - K_D s  (+ armature qdd_r + friction(qd)),
        m_hat_dot = -Gamma Y^T s  (then projection, optional sigma-modification),
    Y m = M(q) qdd_r + C(q, qd) qd_r + g(q) with C the Christoffel-symbol factorisation,
    for which M_dot - 2 C is skew-symmetric — the property the Lyapunov function
    V = 1/2 s^T M s + 1/2 m~^T Gamma^-1 m~ needs (dV/dt = -s^T K_D s).

    Y from two masses-only regressor calls: c(v) = C(q, v) v is a quadratic form, so
    C(q, v) w = 1/4 [c(v + w) - c(v - w)] (polarisation; note 1/4, not 1/2), and with
    W(q, v, a) = M a + c(v) + g per column,
        Y = 2 W(q, (qd + qd_r) / (2 sqrt 2), qdd_r / 2) - W(q, (qd - qd_r) / 2, 0)
          = M qdd_r + 1/4 c(qd + qd_r) - 1/4 c(qd - qd_r) + g.

    `estimate="inertial"` (controllers/inertial.py): all ten parameters of every link,
    pi_hat, every pseudo-inertia kept > 0 at every step; Y from two calls of the full
    regressor (each of its columns is a quadratic form in the velocity too). Two laws:
    - `adaptation="composite"` with gamma = 0 (the scenarios' setting): least squares on
      the torque prediction error (Slotine & Li, "Composite adaptive control of robot
      manipulators", Automatica 25(4), 1989; the tracking term left out as in ACTC's
      default), in InertialEstimate's information form with forgetting and the projection
      onto J_i >= eps_i (`forgetting`, `ls_prior`, `shape_prior`, `torque_scale` as in
      AdaptiveCTC). Slotine-Li reads no acceleration, and needs none here: the torque
      tau_k was held over the last sample, so with the mean acceleration over it,
      (qd_k+1 - qd_k) / dt (exact), and the midpoint state, tau_k - known =
      Y(q_mid, qd_mid, (qd_k+1 - qd_k) / dt) pi + O(dt^2) (the one-sample case of Slotine
      & Li's filtered prediction error). The data set the gain, so the rate does not
      depend on the model's own masses (docs/references.md §3).
    - `adaptation="gradient"` (default): the natural adaptation law
      pi_hat_dot = -gamma_i (grad^2 F)^-1 Y^T s (Lee, Kwon & Park 2018), whose
      Bregman-divergence Lyapunov function V = 1/2 s^T M s + sum_i d_F(pi_i || pi_hat_i) /
      gamma_i has the same dV/dt = -s^T K_D s, stepped along the geodesic that keeps every
      pseudo-inertia > 0; gamma_i = 4 Gamma_i / m_i^2 (`natural_gains`). Its rate grows with
      the square of the estimate: worse settled than masses-only at x1.5 and x2, diverged
      at x0.5 (docs/references.md §3).
    m_min, m_max None, sigma 0, no adapt_payload. Numpy only.
    """

    def __init__(self, model: Robot, Lambda: Any, K_D: Any, gamma: Any, m_min: Any, m_max: Any,
                 sigma: float = 0.0, adapt_payload: bool = False, *,
                 sample_time: float = 1e-3, estimate: str = "masses",
                 adaptation: str = "gradient", forgetting: float = COMPOSITE_FORGETTING,
                 ls_prior: float = COMPOSITE_PRIOR, torque_scale: Any = None,
                 shape_prior: Any = SHAPE_PRIOR, name: str = "slotine") -> None:
        n = model.dof if isinstance(model, Robot) else None
        self.Lambda, self.K_D = pd_gains(Lambda, K_D, n, name, ("Lambda", "K_D"))
        inertial = _check_estimate(estimate, name)
        if adaptation not in ADAPTATIONS:
            raise ValueError(f"{name}: adaptation = {adaptation!r}; allowed: "
                             f"{', '.join(ADAPTATIONS)}")
        composite = adaptation == "composite"
        if composite and not inertial:
            raise ValueError(f"{name}: adaptation='composite' needs estimate='inertial' "
                             f"(the masses-only Slotine-Li is a gradient law)")
        if composite and not (np.ndim(gamma) == 0 and float(gamma) == 0.0):
            raise ValueError(
                f"{name}: estimate='inertial' with adaptation='composite' needs gamma = 0 "
                f"(least squares alone; got gamma = {gamma}): its information-form "
                f"estimate would discard a gradient step")
        self.adaptation = adaptation
        if inertial:
            self._init_inertial(model, gamma, m_min, m_max, sigma, adapt_payload, name,
                                allow_zero_gamma=composite)
        else:
            self._init_estimator(model, gamma, m_min, m_max, sigma, adapt_payload, name)
        self.estimate = estimate
        _check_sample_time(sample_time, name)
        ins, outs = _adaptive_ports(n, self._r, measured_qdd=False, inertial=inertial)
        self._init_block(name, ins, outs, sample_time, {
            "Lambda": self.Lambda.copy(), "K_D": self.K_D.copy(), "gamma": gamma,
            "m_min": None if self._lo is None else self._lo.copy(),
            "m_max": None if self._hi is None else self._hi.copy(), "sigma": self._sigma,
            "adapt_payload": adapt_payload, "model": model.name,
            "model_masses": self._theta0.copy(),
        })
        if inertial:
            self._pihat = self._out["inertial_hat"]
            self._inertial.configure_natural(self._gnat, self.sample_time)
            self.parameters.update({"estimate": "inertial", "gamma_natural": self._gnat.copy()})
            if composite:
                self._init_least_squares(model, forgetting, ls_prior, torque_scale, name)
                shape = as_vector(shape_prior, n, f"{name}: shape_prior")
                if np.any(shape <= 0.0):
                    raise ValueError(f"{name}: shape_prior must be > 0, got {shape.tolist()}")
                self._inertial.configure_least_squares(self._sqrt_r, float(forgetting),
                                                       float(ls_prior), shape,
                                                       self.sample_time)
                self.parameters["shape_prior"] = shape.copy()
                # the previous sample (q, qd, tau) and the interval's midpoint state
                self._prev = np.empty((3, n))
                self._mid = np.empty((3, n))
                self._Yls = np.empty((n, NP * n))
                self._inv_dt = 1.0 / self.sample_time
        self._tracking = not (self._gdiag is not None and not np.any(self._gdiag))
        self._have_prev = False
        self._tau, self._mhat = self._out["tau"], self._out["m_hat"]
        # psi = [q~; q~_dot]; one product G psi gives, stacked (see _regress):
        #   v2 = s / 2 = 1/2 (Lambda q~ + q~'),  z1 = k1 (q~' - Lambda q~),  z2 = -1/2 Lambda q~'
        k1 = 1.0 / (2.0 * math.sqrt(2.0))
        L, eye = np.diag(self.Lambda), np.eye(n)
        self._G = np.block([[0.5 * L, 0.5 * eye], [-k1 * L, k1 * eye],
                            [np.zeros((n, n)), -0.5 * L]])
        self._psi = np.empty(2 * n)
        self._qt, self._qtd = self._psi[:n], self._psi[n:]
        self._Z = np.empty(3 * n)
        self._v2, self._v1, self._a1 = self._Z[:n], self._Z[n:2 * n], self._Z[2 * n:]
        self._k1x2 = 2.0 * k1
        self._KD2 = 2.0 * self.K_D
        self._zero = np.zeros(n)
        self._W2 = np.empty((n, self._c))
        self._tmp = np.empty(n)
        self._qddr = np.empty(n)
        self._g = np.empty(self._c if inertial else self._r)
        self._prepare_gains()
        # m_hat' = -Gamma Y^T s = -2 Gamma Y^T v2: fold the -2 into the gain
        if self._gdt is not None:
            self._gdt *= -2.0
        else:
            self._gmdt *= -2.0
        self.reset(0.0)

    @property
    def s(self) -> np.ndarray:
        """The sliding variable s = q~' + Lambda q~ of the last evaluation."""
        return 2.0 * self._v2

    def _regress(self, inputs: Mapping[str, np.ndarray]) -> None:
        """Y into self._W and s / 2 into self._v2, at the inputs.

        qd_r = qd_d - Lambda q~ and qdd_r = qdd_d - Lambda q~' enter only through the
        regressor arguments v1 = (qd + qd_r) / (2 sqrt 2) = k1 (2 qd_d + q~' - Lambda q~),
        a1 = qdd_r / 2 and v2 = (qd - qd_r) / 2 = s / 2.
        """
        q, qd = inputs["q"], inputs["qd"]
        np.subtract(q, inputs["q_d"], out=self._qt)
        np.subtract(qd, inputs["qd_d"], out=self._qtd)
        np.dot(self._G, self._psi, out=self._Z)
        v1, a1, tmp = self._v1, self._a1, self._tmp
        np.multiply(inputs["qd_d"], self._k1x2, out=tmp)
        v1 += tmp
        np.multiply(inputs["qdd_d"], 0.5, out=tmp)
        a1 += tmp
        self._mreg(q, v1, a1, self._W)                   # checks q, v1, a1 in C++
        self._mreg(q, self._v2, self._zero, self._W2)
        self._W *= 2.0
        self._W -= self._W2                              # Y = M qdd_r + C(q, qd) qd_r + g

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        tau = self._tau
        try:
            self._check_shapes(inputs)
            self._regress(inputs)
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        np.dot(self._W, self._theta, out=tau)
        np.multiply(self._KD2, self._v2, out=self._tmp)  # K_D s
        tau -= self._tmp
        if self._known:
            np.multiply(self._a1, 2.0, out=self._qddr)
            self._known_terms(tau, inputs["qd"], self._qddr)
        return self._publish(t)

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        if self.adaptation == "composite" and t != self._t_cache:
            self.outputs(t, inputs)  # the torque of this instant is held over the next sample
        if t != self._t_cache:  # else outputs() at this t left Y and s in place
            try:
                self._check_shapes(inputs)
                self._regress(inputs)
            except (KeyError, AttributeError, TypeError, ValueError) as exc:
                self._fail(inputs, exc)
        if self._inertial is not None:
            try:
                if self._tracking:
                    np.dot(self._WTr, self._v2, out=self._g)   # Y^T s / 2
                    self._g *= -2.0                           # the law's g = -Y^T s
                    self._inertial.natural_step(self._g)
                if self.adaptation == "composite":
                    self._interval_least_squares(inputs)
            except np.linalg.LinAlgError as exc:
                self._fail(inputs, exc)
            return
        np.dot(self._WTr, self._v2, out=self._g)         # Y^T s / 2
        self._step_estimates(self._g)

    def _interval_least_squares(self, inputs: Mapping[str, np.ndarray]) -> None:
        """The composite law's prediction-error step without a measured acceleration: over
        the last sample the torque tau_k was held, and (qd_k+1 - qd_k) / dt is the mean
        acceleration over it exactly, so tau_k = Y(q_mid, qd_mid, (qd_k+1 - qd_k) / dt) pi
        + known, to O(dt^2) at the interval's midpoint (q_mid, qd_mid) (docs/references.md
        §3). One information-form least-squares step on it, then this sample kept."""
        q, qd = inputs["q"], inputs["qd"]
        prev, mid = self._prev, self._mid
        if self._have_prev:
            np.add(prev[0], q, out=mid[0])
            mid[0] *= 0.5
            np.add(prev[1], qd, out=mid[1])
            mid[1] *= 0.5
            np.subtract(qd, prev[1], out=mid[2])
            mid[2] *= self._inv_dt
            self._mreg(mid[0], mid[1], mid[2], self._Yls)
            eps = self._eps                               # the rigid-body torque held
            eps[:] = prev[2]
            if self._known:
                np.negative(eps, out=eps)
                self._known_terms(eps, mid[1], mid[2])
                np.negative(eps, out=eps)
            self._inertial.least_squares_step(self._Yls, eps)
        prev[0], prev[1], prev[2] = q, qd, self._tau
        self._have_prev = True

    def reset(self, t0: float) -> None:
        super().reset(t0)
        self._have_prev = False


def sampled_update_radius(model: Robot, kp: Any, kv: Any, gamma: Any, q: Any, qd: Any,
                          qdd: Any, sample_time: float = 1e-3) -> float:
    """Spectral radius of the sampled ACTC loop (gradient law, eq. 5.19) frozen at one
    state (q, qd, qdd) of the trajectory: > 1 means the Euler update at this gain is
    unstable there (docs/references.md §3, "stability of the sampled update").

    The tracking error obeys eq. 5.5, e'' = -K_p e - K_v e' + G m~ with
    G = M_hat(q)^-1 W(q, qd, qdd) and m~ = m - m_hat; the torque is held over a sample,
    so e, e' advance as a double integrator driven by the held e''; the estimates take
    one Euler step of eq. 5.19, m~+ = m~ - dt Gamma G^T B^T P psi. With x = [e; e'; m~]
    that is x+ = Phi x, and Phi's spectral radius decides the frozen loop's stability."""
    kp_v, kv_v = pd_gains(kp, kv, model.dof, "sampled_update_radius")
    dt = float(sample_time)
    _check_sample_time(dt, "sampled_update_radius")
    return _FrozenLoop(model, kp_v, kv_v, q, qd, qdd, dt).radius(gamma)


class _FrozenLoop:
    """The parts of `sampled_update_radius`'s Phi that do not depend on the gain, computed
    once per state, so that `sampled_gain_limit`'s bisection over the gain only forms the
    estimate rows and the eigenvalues (the same operations as a fresh call, so the same
    radius to the last bit)."""

    def __init__(self, model: Robot, kp_v: np.ndarray, kv_v: np.ndarray, q: Any, qd: Any,
                 qdd: Any, dt: float, P: np.ndarray | None = None) -> None:
        n = model.dof
        W = model.mass_regressor(q, qd, qdd)
        self.n, self.r, self.dt = n, W.shape[1], dt
        self.G = np.linalg.solve(model.mass_matrix(q), W)
        P = lyapunov_P(kp_v, kv_v) if P is None else P
        self.BtP = P[n:, :]                               # B^T P, (n, 2n)
        # e'' held over the sample: [-K_p, -K_v, G] x
        acc = np.hstack([-np.diag(kp_v), -np.diag(kv_v), self.G])
        Phi = np.eye(2 * n + self.r)
        Phi[:n, :] += 0.5 * dt * dt * acc
        Phi[:n, n:2 * n] += dt * np.eye(n)
        Phi[n:2 * n, :] += dt * acc
        self.Phi0 = Phi

    def radius(self, gamma: Any) -> float:
        gd, gm = _gamma(gamma, self.r, "sampled_update_radius")
        Gam = np.diag(gd) if gd is not None else gm
        Phi = self.Phi0.copy()
        n = self.n
        Phi[2 * n:, :2 * n] -= self.dt * Gam @ self.G.T @ self.BtP
        return float(np.max(np.abs(np.linalg.eigvals(Phi))))


def sampled_gain_limit(model: Robot, kp: Any, kv: Any, gamma_shape: Any, states: Any,
                       sample_time: float = 1e-3, *, quantile: float = 0.5) -> float:
    """The largest multiplier c for which Gamma = c gamma_shape keeps the frozen sampled
    loop (`sampled_update_radius`) stable, taken as the `quantile` over the states
    (q, qd, qdd) of a trajectory: the loop is time-varying, and it diverges once the gain
    is unstable over a good part of the path, not at its single worst instant (the median
    predicts the measured boundary; docs/references.md §3)."""
    kp_v, kv_v = pd_gains(kp, kv, model.dof, "sampled_gain_limit")
    dt = float(sample_time)
    _check_sample_time(dt, "sampled_gain_limit")
    P = lyapunov_P(kp_v, kv_v)
    shape = np.asarray(gamma_shape, dtype=float)
    limits = []
    for q, qd, qdd in states:
        loop = _FrozenLoop(model, kp_v, kv_v, q, qd, qdd, dt, P)

        def unstable(c: float, loop: _FrozenLoop = loop) -> bool:
            return loop.radius(c * shape) > 1.0 + 1e-9
        lo, hi = 1e-6, 1.0
        while not unstable(hi):
            lo, hi = hi, hi * 4.0
            if hi > 1e12:
                break
        for _ in range(40):
            mid = math.sqrt(lo * hi)
            if unstable(mid):
                hi = mid
            else:
                lo = mid
            if hi / lo < 1.001:
                break
        limits.append(lo)
    if not limits:
        raise ValueError("sampled_gain_limit: no states given")
    return float(np.quantile(limits, quantile))


def pseudo_inertia(pi: Any) -> np.ndarray:
    """The 4x4 pseudo-inertia J = [[Sigma, h], [h^T, m]] of a body's inertial parameters
    pi = [m, h = m c, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] (inertia about the body origin),
    Sigma = 1/2 tr(I) 1 - I. J > 0 is exactly physical consistency: m > 0, inertia about
    the CoM positive definite with the triangle inequality (Wensing, Kim & Slotine,
    IEEE RA-L 3(1):60-67, 2018)."""
    p = np.asarray(pi, dtype=float)
    ixx, ixy, ixz, iyy, iyz, izz = p[4:10]
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    J = np.empty((4, 4))
    J[:3, :3] = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    J[:3, 3] = J[3, :3] = p[1:4]
    J[3, 3] = p[0]
    return J


def _from_pseudo_inertia(J: np.ndarray, out: np.ndarray) -> None:
    sigma = J[:3, :3]
    inertia = np.trace(sigma) * np.eye(3) - sigma
    out[0] = J[3, 3]
    out[1:4] = J[:3, 3]
    out[4:10] = inertia[(0, 0, 0, 1, 1, 2), (0, 1, 2, 1, 2, 2)]


class PayloadAdaptiveCTC(BlockBase):
    """Adaptive CTC that estimates an unknown flange payload on line: its ten inertial
    parameters pi_p = [m, m c, I_O] (mass, first moment and inertia about the last body's
    origin, last-body axes), the link parameters being the model's.

    tau = ID_model(q, qd, u) + Y_n(q, qd, u) pi_p_hat, u = qdd_d + K_v e' + K_p e, with
    Y_n the last link's ten columns of the standard regressor (Atkeson, An & Hollerbach
    1986; docs/references.md §2): a payload rigidly on the flange adds its parameters to
    the last link's. Update: weighted least squares with forgetting (as the composite law
    of `AdaptiveCTC`, here in information form) on the payload torque
    tau - ID_model(q, qd, qdd) = Y_n(q, qd, qdd) pi_p, then the projection onto physically
    consistent parameters: the pseudo-inertia's eigenvalues clipped to >= `min_eigenvalue`
    (Wensing, Kim & Slotine 2018), so every estimate has m > 0 and a positive-definite
    inertia obeying the triangle inequality.
    numpy only (one regressor and one inverse dynamics call per evaluation).
    """

    def __init__(self, model: Robot, kp: Any, kv: Any, *, forgetting: float = 0.1,
                 ls_prior: float = 1000.0, torque_scale: Any = None,
                 min_eigenvalue: float = 1e-6, sample_time: float = 1e-3,
                 name: str = "actc") -> None:
        if not isinstance(model, Robot):
            raise ValueError(f"{name}: model must be a plant.Robot, got {type(model).__name__}")
        n = model.dof
        self.kp, self.kv = pd_gains(kp, kv, n, name)
        _check_sample_time(sample_time, name)
        if model.payload.mass > 0.0:
            raise ValueError(f"{name}: the model must not have a payload (it is estimated)")
        ins, outs = tracking_inputs(n) + (Port("qdd", n, (), "rad/s^2",
                                               "measured accelerations (read by update only)"),), (
            Port("tau", n, ("q_d", "qd_d", "qdd_d", "q", "qd"), "N m", "joint torques"),
            Port("pi_hat", 10, (), "kg, kg m, kg m^2",
                 "payload estimate [m, m c, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] about the last "
                 "body's origin, its axes"),
        )
        self.model, self.dof = model, n
        self._init_block(name, ins, outs, sample_time, {
            "kp": self.kp.copy(), "kv": self.kv.copy(), "model": model.name,
            "forgetting": float(forgetting), "ls_prior": float(ls_prior)})
        if torque_scale is None:
            lim = model.joint_limits.torque
            torque_scale = lim if np.all(np.isfinite(lim)) else np.ones(n)
        self._sqrt_r = 1.0 / as_vector(torque_scale, n, f"{name}: torque_scale")
        if not (math.isfinite(float(forgetting)) and forgetting >= 0.0 and ls_prior > 0.0):
            raise ValueError(f"{name}: need forgetting >= 0 and ls_prior > 0")
        self._info0 = np.eye(10) / float(ls_prior) ** 2  # prior information P0^-1
        self._fdt = float(forgetting) * sample_time
        self._eig_min = float(min_eigenvalue)
        self._cols = slice(10 * (n - 1), 10 * n)
        self._Y = np.empty((n, 10 * n))
        self._tau, self._pi = self._out["tau"], self._out["pi_hat"]
        self._u = np.empty(n)
        self._t_cache = math.nan
        self.consistent_steps = 0  # steps whose estimate was checked consistent (J > 0)
        self.reset(0.0)

    def reset(self, t0: float) -> None:
        self._theta = np.zeros(10)
        self._theta[0] = self._eig_min  # start at "no payload", just inside J > 0
        self._project()
        self._info = self._info0.copy()
        self._rhs = np.zeros(10)
        self._t_cache = math.nan
        self.consistent_steps = 0

    @property
    def estimates(self) -> np.ndarray:
        return self._theta.copy()

    def payload(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(mass, CoM in flange axes, inertia about the CoM in flange axes) of the estimate
        (the inverse of Robot.with_payload's placement)."""
        m = float(self._theta[0])
        R_tip, p_tip = self.model.tip_frame
        c_body = self._theta[1:4] / m
        J = pseudo_inertia(self._theta)
        sigma_c = J[:3, :3] - m * np.outer(c_body, c_body)
        inertia_c = np.trace(sigma_c) * np.eye(3) - sigma_c
        return m, R_tip.T @ (c_body - p_tip), R_tip.T @ inertia_c @ R_tip

    def _project(self) -> None:
        w, V = np.linalg.eigh(pseudo_inertia(self._theta))
        if w[0] < self._eig_min:
            J = (V * np.maximum(w, self._eig_min)) @ V.T
            _from_pseudo_inertia(0.5 * (J + J.T), self._theta)

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        try:
            self._check_shapes(inputs)
            q, qd = inputs["q"], inputs["qd"]
            u = self._u
            np.subtract(inputs["q_d"], q, out=u)
            u *= self.kp
            u += self.kv * (inputs["qd_d"] - qd) + inputs["qdd_d"]
            self.model.inverse_dynamics(q, qd, u, None, self._tau)
            self.model.regressor(q, qd, u, self._Y)
            self._tau += self._Y[:, self._cols] @ self._theta
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        self._pi[:] = self._theta
        self._t_cache = t
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        if t != self._t_cache:
            self.outputs(t, inputs)
        try:
            q, qd, qdd = inputs["q"], inputs["qd"], inputs["qdd"]
            eps = self._tau - self.model.inverse_dynamics(q, qd, qdd)
            self.model.regressor(q, qd, qdd, self._Y)
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        # information form (numerically robust with 10 parameters and 6 equations a
        # sample): Lambda = Lambda_0 + sum W_r^T W_r, b = Lambda_0 theta_0 + sum W_r^T y_r,
        # the sums forgotten at rate `forgetting` (toward the prior, so Lambda >= Lambda_0)
        Wr = self._sqrt_r[:, None] * self._Y[:, self._cols]
        keep = 1.0 - self._fdt
        self._info *= keep
        self._info += (1.0 - keep) * self._info0 + Wr.T @ Wr
        self._rhs *= keep
        self._rhs += Wr.T @ (self._sqrt_r * eps)
        self._theta[:] = np.linalg.solve(self._info, self._rhs)
        self._project()
        if np.linalg.eigvalsh(pseudo_inertia(self._theta))[0] > 0.0:
            self.consistent_steps += 1
