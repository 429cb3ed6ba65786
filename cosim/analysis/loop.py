"""The per-joint CTC loop, continuous and sampled, with the mass factor as a loop gain.

Part of cosim.analysis (see its package docstring).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np
import scipy.linalg
import scipy.optimize

from .linearize import _MARGIN_CHECK


# ====================================================================== 2. per-joint loop
@dataclass
class JointLoop:
    """One joint's computed-torque loop; see `joint_loop`. Frequencies in rad/s, margins
    as ratios (gain) and degrees (phase); None where a quantity does not exist, with the
    reason in `flags`."""

    kp: float
    kv: float
    alpha: float
    ts: float | None
    delay: int
    loop: ct.StateSpace          # alpha * L, broken at the plant input (u -> v)
    closed: ct.StateSpace        # q_d -> [q, e] with qd_d = qdd_d = 0
    poles: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray
    stable: bool
    gain_margin: float | None = None         # upper, of alpha * L (inf if none)
    gain_margin_lower: float | None = None   # largest tolerable gain reduction (0 if none)
    phase_margin: float | None = None        # degrees
    w_phase_crossover: float | None = None   # where the gain margin is read
    w_gain_crossover: float | None = None    # where the phase margin is read
    alpha_max: float | None = None           # largest tolerable mass over-estimate
    alpha_min: float | None = None           # smallest tolerable mass under-estimate
    bandwidth: float | None = None           # -3 dB of q/q_d
    flags: list[str] = field(default_factory=list)

    @property
    def discrete(self) -> bool:
        return self.ts is not None

    def dominant(self) -> tuple[float, float]:
        """(omega_n, zeta) of the two slowest poles read as s^2 + 2 zeta omega_n s + omega_n^2
        (eq. 4.20); sampled poles mapped by s = ln(z) / Ts."""
        if self.discrete:
            with np.errstate(divide="ignore"):
                s = np.log(self.poles.astype(complex)) / self.ts
        else:
            s = self.poles.astype(complex)
        s = s[np.argsort(-s.real)][:2]
        c0 = float(np.real(s[0] * s[1]))
        c1 = float(-np.real(s[0] + s[1]))
        if c0 <= 0.0:
            return math.nan, math.nan
        wn = math.sqrt(c0)
        return wn, c1 / (2.0 * wn)

    def summary(self) -> dict[str, Any]:
        def num(x: float | None) -> float | str | None:
            if x is None:
                return None
            return "inf" if math.isinf(x) else float(x)

        order = np.argsort(-np.abs(self.poles)) if self.discrete else np.argsort(
            -self.poles.real)
        wn, zeta = self.dominant()
        return {
            "kp": self.kp, "kv": self.kv, "alpha": self.alpha, "ts": self.ts,
            "delay": self.delay, "stable": self.stable,
            "dominant_wn": num(wn), "dominant_zeta": num(zeta),
            "poles": [[float(p.real), float(p.imag)] for p in self.poles[order]],
            "natural_frequency": [num(w) for w in self.wn[order]],
            "damping": [num(z) for z in self.zeta[order]],
            "gain_margin": num(self.gain_margin),
            "gain_margin_lower": num(self.gain_margin_lower),
            "phase_margin_deg": num(self.phase_margin),
            "w_phase_crossover": num(self.w_phase_crossover),
            "w_gain_crossover": num(self.w_gain_crossover),
            "alpha_max": num(self.alpha_max),
            "alpha_min": num(self.alpha_min),
            "bandwidth": num(self.bandwidth),
            "flags": list(self.flags),
        }


def _loop_matrices(kp: float, kv: float, ts: float | None, delay: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the unit-gain loop L: u -> v = kp q + kv qd through the double
    integrator q'' = u (eq. 4.10), ZOH-sampled and delayed by z^-delay when ts is given."""
    Ac = np.array([[0.0, 1.0], [0.0, 0.0]])
    Bc = np.array([[0.0], [1.0]])
    Ck = np.array([[kp, kv]])
    if ts is None:
        return Ac, Bc, Ck
    # exact ZOH of the double integrator
    Ad = np.array([[1.0, ts], [0.0, 1.0]])
    Bd = np.array([[0.5 * ts * ts], [ts]])
    if delay == 0:
        return Ad, Bd, Ck
    m = 2 + delay
    A = np.zeros((m, m))
    A[:2, :2] = Ad
    A[:2, 2 + delay - 1:] = Bd          # the plant sees the oldest stored input
    for i in range(1, delay):
        A[2 + i, 2 + i - 1] = 1.0       # shift register of past inputs
    B = np.zeros((m, 1))
    B[2, 0] = 1.0
    C = np.zeros((1, m))
    C[0, :2] = Ck[0]
    return A, B, C


def _freq_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, x: np.ndarray) -> np.ndarray:
    """C (x I - A)^-1 B for each complex x (SISO)."""
    k = A.shape[0]
    M = x[:, None, None] * np.eye(k)[None] - A[None]
    sol = np.linalg.solve(M, np.broadcast_to(B, (x.size, k, 1)))
    return (C[None] @ sol)[:, 0, 0]


def _is_stable(A: np.ndarray, discrete: bool) -> bool:
    eig = np.linalg.eigvals(A)
    return bool(np.all(np.abs(eig) < 1.0)) if discrete else bool(np.all(eig.real < 0.0))


def _refine(fun: Callable[[float], float], grid: np.ndarray, values: np.ndarray) -> list[float]:
    roots = []
    for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0):
        roots.append(scipy.optimize.brentq(fun, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14))
    roots.extend(float(grid[i]) for i in np.flatnonzero(values == 0.0))
    return roots


def _checked_delay(kp: float, kv: float, alpha: float, ts: float | None, delay: int) -> int:
    """The loop settings checked (ValueError naming the bad one); the delay as an int."""
    for what, v in (("kp", kp), ("kv", kv), ("alpha", alpha)):
        if not np.isfinite(v):
            raise ValueError(f"{what} must be finite, got {v}")
    if alpha <= 0.0:
        raise ValueError(f"alpha (the controller's mass factor) must be > 0, got {alpha}")
    if ts is not None and (not np.isfinite(ts) or ts <= 0.0):
        raise ValueError(f"ts (sample time) must be finite and > 0, got {ts}")
    if int(delay) != delay or delay < 0:
        raise ValueError(f"delay must be a whole number of samples >= 0, got {delay}")
    delay = int(delay)
    if ts is None and delay:
        raise ValueError("a computational delay needs a sample time ts")
    return delay


def _closed_matrices(A: np.ndarray, B: np.ndarray, C: np.ndarray, kp: float, alpha: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the closed loop from q_d: u = alpha (kp (q_d - q) - kv qd); outputs q and
    e = q_d - q."""
    Acl = A - alpha * B @ C
    Bcl = alpha * kp * B
    Ccl = np.zeros((2, A.shape[0]))
    Ccl[0, 0] = 1.0
    Ccl[1, 0] = -1.0
    return Acl, Bcl, Ccl


def _response_at(A: np.ndarray, B: np.ndarray, C: np.ndarray, ts: float | None,
                 w: np.ndarray) -> np.ndarray:
    """C (x I - A)^-1 B at the frequencies w [rad/s]: x = exp(j w ts) sampled, j w
    continuous (ts None)."""
    x = np.exp(1j * w * ts) if ts is not None else 1j * w
    return _freq_response(A, B, C, x)


def _frequency_grid(kp: float, kv: float, ts: float | None) -> np.ndarray:
    """From well below the loop's corner to Nyquist (or far above the corner)."""
    w_corner = max(math.sqrt(abs(kp)), abs(kv), 1e-3)
    w_hi = math.pi / ts if ts is not None else 1e4 * w_corner
    w = np.geomspace(1e-4 * w_corner, w_hi, 20000)
    if ts is not None:
        w[-1] = math.pi / ts
    return w


def _set_gain_margins(res: JointLoop, A: np.ndarray, B: np.ndarray, C: np.ndarray,
                      L_at: Callable[[np.ndarray], np.ndarray], w: np.ndarray,
                      Lw: np.ndarray) -> None:
    """The upper and lower gain margins, alpha_max and alpha_min: the critical factors k
    (-1/L real and positive where Im L = 0 and Re L < 0) nearest alpha where the stability
    really changes."""
    alpha, ts, discrete = res.alpha, res.ts, res.discrete
    crit: list[tuple[float, float]] = []
    for wc in _refine(lambda v: float(L_at(np.array([v]))[0].imag), w, Lw.imag):
        val = L_at(np.array([wc]))[0]
        if val.real < 0.0:
            crit.append((-1.0 / val.real, wc))
    if discrete:
        val = L_at(np.array([math.pi / ts]))[0]
        if val.real < 0.0:
            crit.append((-1.0 / val.real, math.pi / ts))
    # critical mass factors k (alpha at which the loop k L is marginal)
    above = sorted((k, wc) for k, wc in crit if k > alpha)
    below = sorted(((k, wc) for k, wc in crit if k < alpha), reverse=True)

    def check(k: float, up: bool) -> bool:
        inside = _is_stable(A - k * (1 - _MARGIN_CHECK if up else 1 + _MARGIN_CHECK) * B @ C,
                            discrete)
        outside = _is_stable(A - k * (1 + _MARGIN_CHECK if up else 1 - _MARGIN_CHECK) * B @ C,
                             discrete)
        return inside and not outside

    # the margin is the first critical factor where the stability really changes
    res.gain_margin = math.inf
    for k, wc in above:
        if check(k, up=True):
            res.gain_margin = k / alpha
            res.alpha_max = k
            res.w_phase_crossover = wc
            break
    else:
        res.alpha_max = math.inf
    res.gain_margin_lower = 0.0
    res.alpha_min = 0.0
    for k, _wc in below:
        if check(k, up=False):
            res.gain_margin_lower = k / alpha
            res.alpha_min = k
            break
    if math.isinf(res.gain_margin):
        res.flags.append("no phase crossover: the gain margin is infinite")


def _set_phase_margin(res: JointLoop, L_at: Callable[[np.ndarray], np.ndarray],
                      w: np.ndarray, Lw: np.ndarray) -> None:
    """The phase margin where |alpha L| = 1 (the crossing nearest 0 deg of margin)."""
    alpha = res.alpha
    mag = np.log(np.abs(alpha * Lw))
    pms = []
    for wc in _refine(lambda v: float(np.log(abs(alpha * L_at(np.array([v]))[0]))), w, mag):
        ph = math.degrees(np.angle(-L_at(np.array([wc]))[0]))   # 180 deg + arg L, wrapped
        pms.append((ph, wc))
    if pms:
        res.phase_margin, res.w_gain_crossover = min(pms, key=lambda p: abs(p[0]))
    else:
        res.flags.append("no gain crossover below the Nyquist frequency: no phase margin")


def _set_bandwidth(res: JointLoop, Acl: np.ndarray, Bcl: np.ndarray, Ccl: np.ndarray,
                   w: np.ndarray) -> None:
    """The bandwidth of q/q_d: the first frequency where |T| falls to |T(0)| / sqrt(2)."""
    ts, discrete = res.ts, res.discrete

    def T_at(wv: np.ndarray) -> np.ndarray:
        return _response_at(Acl, Bcl, Ccl[:1], ts, wv)

    t0 = abs(_freq_response(Acl, Bcl, Ccl[:1], np.array([1.0 if discrete else 0.0]))[0])
    gap = np.abs(T_at(w)) - t0 / math.sqrt(2.0)
    idx = np.flatnonzero((gap[:-1] > 0) & (gap[1:] <= 0))
    if idx.size:
        i = idx[0]
        res.bandwidth = scipy.optimize.brentq(
            lambda v: abs(T_at(np.array([v]))[0]) - t0 / math.sqrt(2.0), w[i], w[i + 1],
            xtol=1e-12)
    else:
        res.flags.append("|q/q_d| stays above -3 dB up to the Nyquist frequency")


def joint_loop(kp: float, kv: float, *, alpha: float = 1.0, ts: float | None = None,
               delay: int = 0) -> JointLoop:
    """Analyse one joint of the CTC loop: plant q'' = alpha u (exact-structure model scaled
    by alpha, notes section 3), outer loop u = K_p e + K_v e' (eq. 4.12 with e = q_d - q),
    sampled with a zero-order hold at `ts` and a computational delay of `delay` samples
    when `ts` is given.

    Gain margins come from the frequencies where the loop's phase crosses -180 deg
    (k = -1/L there); each reported margin is confirmed by the closed-loop eigenvalues just
    inside and just outside it. alpha_max is the upper gain margin of the loop at alpha = 1."""
    delay = _checked_delay(kp, kv, alpha, ts, delay)
    kp, kv, alpha = float(kp), float(kv), float(alpha)
    A, B, C = _loop_matrices(kp, kv, ts, delay)
    discrete = ts is not None
    dt = ts if discrete else 0
    loop = ct.ss(A, B, alpha * C, 0.0, dt, inputs=["u"], outputs=["v"], name="alpha_L")
    Acl, Bcl, Ccl = _closed_matrices(A, B, C, kp, alpha)
    closed = ct.ss(Acl, Bcl, Ccl, np.array([[0.0], [1.0]]), dt, inputs=["q_d"],
                   outputs=["q", "e"], name="ctc_joint")
    poles = np.linalg.eigvals(Acl)
    if discrete:
        with np.errstate(divide="ignore"):
            s = np.log(poles.astype(complex)) / ts
        wn = np.abs(s)
        zeta = np.where(np.isfinite(wn) & (wn > 0), -s.real / np.where(wn > 0, wn, 1.0), 1.0)
    else:
        wn = np.abs(poles)
        zeta = np.where(wn > 0, -poles.real / np.where(wn > 0, wn, 1.0), 1.0)
    stable = _is_stable(Acl, discrete)
    res = JointLoop(kp, kv, alpha, ts, delay, loop, closed, poles, wn, zeta, stable)
    if not stable:
        res.flags.append(
            f"UNSTABLE closed loop (kp={kp}, kv={kv}, alpha={alpha}): poles "
            f"{np.round(poles, 6).tolist()}; margins, alpha_max and bandwidth are not defined"
        )
        return res

    w = _frequency_grid(kp, kv, ts)

    def L_at(wv: np.ndarray) -> np.ndarray:
        return _response_at(A, B, C, ts, wv)          # unit-gain loop; alpha applied below

    Lw = L_at(w)
    _set_gain_margins(res, A, B, C, L_at, w, Lw)
    _set_phase_margin(res, L_at, w, Lw)
    _set_bandwidth(res, Acl, Bcl, Ccl, w)
    if res.phase_margin is not None and res.phase_margin < 30.0:
        res.flags.append(f"small phase margin ({res.phase_margin:.1f} deg)")
    return res


def alpha_locus(kp: float, kv: float, alphas: Sequence[float], *, ts: float | None = None,
                delay: int = 0) -> np.ndarray:
    """Closed-loop poles of the joint loop for each mass factor (root locus over alpha)."""
    A, B, C = _loop_matrices(float(kp), float(kv), ts, int(delay))
    return np.array([np.linalg.eigvals(A - a * B @ C) for a in alphas])
