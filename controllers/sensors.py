"""Joint sensors between the plant and the controller: what a real axis measures.

An industrial arm reads each joint through an encoder on its motor: the position is
quantised to one count, turned into joint radians through the gear, and reaches the
controller a servo cycle or two late; the velocity is not measured but differenced from the
counts (and usually low-pass filtered). `JointSensors` models that chain as one discrete
block at the controller's sample time T, per sample k:

    p_k = Q(q_k) + n_k,            Q(x) = r * round(x / r),  n_k ~ N(0, noise_std^2)
    v_k = (p_k - p_{k-1}) / T      (velocity="difference")
    y_k = y_{k-1} + alpha (v_k - y_{k-1}),  alpha = 1 - exp(-2 pi f_c T)   ("filtered")
    v_k = qd_k                     (velocity="measured": a tachometer, no differencing)
    q_meas_k = p_{k-d},  qd_meas_k = v_{k-d} + w_{k-d},  w ~ N(0, velocity_noise_std^2)

`alpha` is the exact discretisation of the first-order low-pass 1/(1 + s / (2 pi f_c)) for a
signal held over each sample, so the filter's step response is 1 - (1 - alpha)^k.

The default resolution, 2 pi / (2^20 * 100) = 6.0e-8 rad per count at the joint: absolute
encoders on industrial servo motors resolve 2^17 to 2^23 counts per motor revolution (20 bit
is the common class of single-turn absolute encoders, e.g. EnDat 2.2 / BiSS-C motor
encoders), and a robot's joint reducers (RV cycloidal and harmonic gears) have ratios of
about 50 to 200:1, around 100:1 at the main axes. One sample of delay (`delay_steps=1`) is
the servo cycle between the drive reading the encoder and the controller acting on it.
These are figures of the class of machine, not of one robot: set `resolution` (or
`counts_per_rev` and `gear_ratio`) from the robot's own data where you have it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ._ports import BlockBase, Port, as_vector, finite

DEFAULT_COUNTS_PER_REV = 2 ** 20
"""Encoder counts per motor revolution of the default (a 20-bit absolute motor encoder)."""

DEFAULT_GEAR_RATIO = 100.0
"""Motor revolutions per joint revolution of the default (a typical main-axis reducer)."""

VELOCITY_MODES = ("difference", "filtered", "measured")


def encoder_resolution(counts_per_rev: float = DEFAULT_COUNTS_PER_REV,
                       gear_ratio: float = DEFAULT_GEAR_RATIO) -> float:
    """Radians per count at the joint: 2 pi / (counts per motor revolution * gear ratio)."""
    c, g = float(counts_per_rev), float(gear_ratio)
    if not (math.isfinite(c) and c > 0.0):
        raise ValueError(f"counts_per_rev must be > 0, got {counts_per_rev}")
    if not (math.isfinite(g) and g > 0.0):
        raise ValueError(f"gear_ratio must be > 0 (motor revolutions per joint revolution), "
                         f"got {gear_ratio}")
    return 2.0 * math.pi / (c * g)


def _resolution(name: str, dof: int, resolution: Any, counts_per_rev: Any,
                gear_ratio: Any) -> np.ndarray:
    """Per-joint rad per count: `resolution`, or from counts and gear (defaults filled in)."""
    if resolution is not None:
        if counts_per_rev is not None or gear_ratio is not None:
            raise ValueError(f"{name}: give either resolution or counts_per_rev/gear_ratio, "
                             f"not both")
        res = as_vector(resolution, dof, f"{name}: resolution")
    else:
        c = as_vector(DEFAULT_COUNTS_PER_REV if counts_per_rev is None else counts_per_rev,
                      dof, f"{name}: counts_per_rev")
        g = as_vector(DEFAULT_GEAR_RATIO if gear_ratio is None else gear_ratio, dof,
                      f"{name}: gear_ratio")
        res = np.array([encoder_resolution(ci, gi) for ci, gi in zip(c, g, strict=True)])
    if np.all(res == 0.0):
        return res  # no quantisation
    bad = np.flatnonzero(~(res > 0.0))
    if bad.size:
        raise ValueError(f"{name}: resolution[{bad[0]}] = {res[bad[0]]} must be > 0 "
                         f"(or 0 for every joint: no quantisation)")
    return res


def _nonnegative(value: Any, dof: int, what: str) -> np.ndarray:
    arr = as_vector(value, dof, what)
    bad = np.flatnonzero(arr < 0.0)
    if bad.size:
        raise ValueError(f"{what}[{bad[0]}] = {arr[bad[0]]} must be >= 0")
    return arr


class JointSensors(BlockBase):
    """Encoders and velocity estimate of every joint: q, qd -> q_meas, qd_meas.

    - `resolution`: rad per count at the joint (scalar or per joint; 0: no quantisation),
      or `counts_per_rev` and `gear_ratio` giving 2 pi / (counts * ratio); the default is
      2^20 counts through 100:1, 6.0e-8 rad (module docstring: where the figures come from).
    - `noise_std` (rad): Gaussian noise added to the quantised positions (so also seen by
      the differenced velocity); `velocity_noise_std` (rad/s): added to the velocity output.
      Both from one numpy Generator seeded with `seed`: the same seed gives the same stream,
      and `reset` restarts it.
    - `delay_steps`: samples between the measurement and the outputs (a ring buffer); with
      1 or more the outputs depend on the block's state only. Before the first measurement
      comes out, the outputs are Q(`q0`) and `qd0`.
    - `velocity`: "difference" (backward difference of the measured positions over T),
      "filtered" (that, through a first-order low-pass at `cutoff_hz`) or "measured" (`qd`
      passed through, with the velocity noise). The first sample has no earlier position:
      its difference is `qd0`, which is also the filter's initial state.
    - `sample_time` T (s): the encoder's sampling, normally the controller's.
    """

    def __init__(self, dof: int, *, resolution: Any = None, counts_per_rev: Any = None,
                 gear_ratio: Any = None, noise_std: Any = 0.0, velocity_noise_std: Any = 0.0,
                 delay_steps: int = 1, velocity: str = "difference",
                 cutoff_hz: float | None = None, seed: int = 0, sample_time: float = 1e-3,
                 q0: Any = 0.0, qd0: Any = 0.0, name: str = "sensors") -> None:
        n = _dof(dof, name)
        if velocity not in VELOCITY_MODES:
            raise ValueError(f"{name}: velocity must be one of {', '.join(VELOCITY_MODES)}, "
                             f"got {velocity!r}")
        if not (isinstance(delay_steps, (int, np.integer)) and not isinstance(delay_steps, bool)
                and delay_steps >= 0):
            raise ValueError(f"{name}: delay_steps must be an integer >= 0, got {delay_steps!r}")
        if not float(sample_time) > 0.0:
            raise ValueError(f"{name}: the velocity difference needs sample_time > 0, got "
                             f"{sample_time}")
        self.alpha = _filter_alpha(name, velocity, cutoff_hz, float(sample_time))
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"{name}: seed must be an integer >= 0, got {seed!r}")
        self.resolution = _resolution(name, n, resolution, counts_per_rev, gear_ratio)
        sig = np.concatenate([_nonnegative(noise_std, n, f"{name}: noise_std"),
                              _nonnegative(velocity_noise_std, n,
                                           f"{name}: velocity_noise_std")])
        self.dof, self.delay_steps, self.velocity, self.seed = n, int(delay_steps), velocity, seed
        self.q0 = as_vector(q0, n, f"{name}: q0")
        self.qd0 = as_vector(qd0, n, f"{name}: qd0")
        deps_q = ("q",) if self.delay_steps == 0 else ()
        deps_v = (("qd",) if velocity == "measured" else ("q",)) if self.delay_steps == 0 else ()
        ins = (Port("q", n, (), "rad", "joint positions"),
               Port("qd", n, (), "rad/s", "joint velocities"))
        outs = (Port("q_meas", n, deps_q, "rad", "measured positions"),
                Port("qd_meas", n, deps_v, "rad/s", "measured (estimated) velocities"))
        self._init_block(name, ins, outs, sample_time, {
            "resolution": self.resolution.tolist(), "noise_std": sig[:n].tolist(),
            "velocity_noise_std": sig[n:].tolist(), "delay_steps": self.delay_steps,
            "velocity": velocity, "cutoff_hz": cutoff_hz, "seed": int(seed)})
        self._sig = sig
        self._noisy = bool(np.any(sig > 0.0))
        self._quantise = bool(np.any(self.resolution > 0.0))
        self._inv_T = 1.0 / self.sample_time
        self._qm, self._qdm = self._out["q_meas"], self._out["qd_meas"]
        # Workspace, allocated once: the current measurement (positions, velocities), the
        # scaled noise of the current sample, the previous position, the filter state, and
        # the delay line of `delay_steps` measurements.
        self._m = np.zeros(2 * n)
        self._z = np.zeros(2 * n)
        self._prev = np.zeros(n)
        self._y = np.zeros(n)
        self._ring = np.zeros((max(self.delay_steps, 1), 2 * n))
        self._head = 0
        self._first = True
        self._rng = np.random.default_rng(seed)
        self.reset(0.0)

    def quantise(self, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Q(q) = resolution * round(q / resolution) into `out` (q itself without one)."""
        if self._quantise:
            np.divide(q, self.resolution, out=out)
            np.rint(out, out=out)
            np.multiply(out, self.resolution, out=out)
        else:
            np.copyto(out, q)
        return out

    def reset(self, t0: float) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._draw()
        self._first = True
        self._y[:] = self.qd0
        self._head = 0
        n = self.dof
        for row in self._ring:
            self.quantise(self.q0, row[:n])
            row[n:] = self.qd0

    def _draw(self) -> None:
        """The next sample's noise (positions, velocities), scaled by the deviations (none
        drawn while both are zero: the noise is then zero whatever the stream)."""
        if not self._noisy:
            return
        self._rng.standard_normal(out=self._z)
        self._z *= self._sig

    def _measure(self, inputs: Mapping[str, np.ndarray]) -> None:
        """This sample's positions (with their noise) and velocity, before the velocity
        noise, into self._m; the block's state is not changed."""
        n = self.dof
        pos, vel = self._m[:n], self._m[n:]
        self.quantise(inputs["q"], pos)
        pos += self._z[:n]
        if self.velocity == "measured":
            np.copyto(vel, inputs["qd"])
            return
        if self._first:
            np.copyto(vel, self.qd0)
        else:
            np.subtract(pos, self._prev, out=vel)
            vel *= self._inv_T
        if self.velocity == "filtered":
            vel -= self._y
            vel *= self.alpha
            vel += self._y

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        n = self.dof
        if self.delay_steps:
            row = self._ring[self._head]
            np.copyto(self._qm, row[:n])
            np.copyto(self._qdm, row[n:])
            return self._out
        try:
            self._check_shapes(inputs)
            self._measure(inputs)
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        if self.validate_inputs and not finite(self._m):
            self._fail(inputs)
        np.copyto(self._qm, self._m[:n])
        np.add(self._m[n:], self._z[n:], out=self._qdm)
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        n = self.dof
        try:
            self._check_shapes(inputs)
            self._measure(inputs)
            if self.validate_inputs and not (finite(inputs["q"]) and finite(inputs["qd"])):
                self._fail(inputs)
        except (KeyError, AttributeError, TypeError, ValueError) as exc:
            self._fail(inputs, exc)
        m = self._m
        np.copyto(self._prev, m[:n])
        np.copyto(self._y, m[n:])
        self._first = False
        if self.delay_steps:
            row = self._ring[self._head]
            np.copyto(row[:n], m[:n])
            np.add(m[n:], self._z[n:], out=row[n:])
            self._head = (self._head + 1) % self.delay_steps
        self._draw()


def _dof(dof: Any, name: str) -> int:
    if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)) or dof < 1:
        raise ValueError(f"{name}: dof must be an integer >= 1, got {dof!r}")
    return int(dof)


def _filter_alpha(name: str, velocity: str, cutoff_hz: float | None, T: float) -> float:
    """alpha = 1 - exp(-2 pi f_c T) of the velocity filter (1.0: no filter)."""
    if velocity != "filtered":
        if cutoff_hz is not None:
            raise ValueError(f"{name}: cutoff_hz = {cutoff_hz} needs velocity=\"filtered\", "
                             f"got velocity={velocity!r}")
        return 1.0
    if cutoff_hz is None:
        raise ValueError(f"{name}: velocity=\"filtered\" needs cutoff_hz (the low-pass's "
                         f"corner frequency in Hz, e.g. 100)")
    f = float(cutoff_hz)
    if not (math.isfinite(f) and f > 0.0):
        raise ValueError(f"{name}: cutoff_hz must be > 0 Hz, got {cutoff_hz}")
    return -math.expm1(-2.0 * math.pi * f * T)
