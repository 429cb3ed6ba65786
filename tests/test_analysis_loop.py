"""The per-joint computed-torque loop (thesis eqs. 4.14-4.21) against closed forms,
python-control and closed-loop eigenvalues."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from cosim import analysis as an

TS = 1e-3


def gains(f_hz: float, zeta: float = 1.0) -> tuple[float, float]:
    wn = 2 * math.pi * f_hz                      # eq. 4.21
    return wn * wn, 2 * zeta * wn


def python_control_loop(kp: float, kv: float, ts: float, delay: int) -> ct.StateSpace:
    """The same loop built independently from python-control's own c2d and a z^-d chain."""
    plant = ct.ss([[0, 1], [0, 0]], [[0], [1]], [[kp, kv]], [[0]])
    loop = ct.c2d(plant, ts, "zoh")
    for _ in range(delay):
        loop = ct.series(ct.ss([[0]], [[1]], [[1]], [[0]], ts), loop)
    return loop


@pytest.mark.parametrize(("f_hz", "expected"), [(5.0, 15.8), (10.0, 7.8), (40.0, 1.8)])
def test_gain_margin_matches_the_notes(f_hz: float, expected: float) -> None:
    kp, kv = gains(f_hz)
    res = an.joint_loop(kp, kv, ts=TS, delay=1)
    assert res.stable
    assert res.gain_margin == pytest.approx(expected, abs=0.1)
    assert res.alpha_max == res.gain_margin            # margin taken at alpha = 1
    # independent: python-control's margin is valid for the delayed loop
    gm, pm, _, _ = ct.margin(python_control_loop(kp, kv, TS, 1))
    assert res.gain_margin == pytest.approx(gm, rel=1e-6)
    assert res.phase_margin == pytest.approx(pm, rel=1e-6)


def test_alpha_max_is_where_the_closed_loop_goes_unstable() -> None:
    kp, kv = gains(10.0)
    res = an.joint_loop(kp, kv, ts=TS, delay=1)
    loop = python_control_loop(kp, kv, TS, 1)
    inside = ct.feedback(res.alpha_max * (1 - 1e-4) * loop, 1).poles()
    outside = ct.feedback(res.alpha_max * (1 + 1e-4) * loop, 1).poles()
    assert np.max(np.abs(inside)) < 1.0 < np.max(np.abs(outside))


def test_no_delay_gain_margin_is_the_closed_form() -> None:
    # ZOH double integrator: L(-1) = -kv Ts / 2 (the position path has a zero at z = -1),
    # so GM = 2 / (kv Ts); python-control's margin misreads the DC -180 deg here.
    kp, kv = gains(10.0)
    res = an.joint_loop(kp, kv, ts=TS, delay=0)
    assert res.gain_margin == pytest.approx(2.0 / (kv * TS), rel=1e-9)
    assert res.w_phase_crossover == pytest.approx(math.pi / TS)


def test_alpha_is_a_loop_gain() -> None:
    kp, kv = gains(10.0)
    nominal = an.joint_loop(kp, kv, ts=TS, delay=1)
    for alpha in (0.5, 1.5, 3.0):
        res = an.joint_loop(kp, kv, alpha=alpha, ts=TS, delay=1)
        assert res.gain_margin == pytest.approx(nominal.alpha_max / alpha, rel=1e-9)
        assert res.alpha_max == pytest.approx(nominal.alpha_max, rel=1e-9)
        np.testing.assert_allclose(np.abs(res.loop.C), alpha * np.abs(nominal.loop.C))


def test_continuous_loop_closed_forms() -> None:
    kp, kv = 100.0, 20.0
    for alpha in (1.0, 0.5, 1.5):
        res = an.joint_loop(kp, kv, alpha=alpha)
        expect = np.roots([1.0, alpha * kv, alpha * kp])      # eq. 4.19 with alpha
        np.testing.assert_allclose(np.sort_complex(res.poles), np.sort_complex(expect),
                                   atol=1e-9)
        assert math.isinf(res.gain_margin)
        # |alpha L(j w)| = 1 at w^4 = alpha^2 (kp^2 + kv^2 w^2); PM = atan(kv w / kp)
        w2 = (alpha**2 * kv**2 + math.sqrt(alpha**4 * kv**4 + 4 * alpha**2 * kp**2)) / 2
        wc = math.sqrt(w2)
        assert res.w_gain_crossover == pytest.approx(wc, rel=1e-9)
        assert res.phase_margin == pytest.approx(math.degrees(math.atan(kv * wc / kp)),
                                                 rel=1e-9)
    res = an.joint_loop(kp, kv)
    # q/q_d = kp / (s + 10)^2: -3 dB at 10 sqrt(sqrt(2) - 1)
    assert res.bandwidth == pytest.approx(10.0 * math.sqrt(math.sqrt(2) - 1), rel=1e-9)
    wn, zeta = res.dominant()
    assert wn == pytest.approx(10.0) and zeta == pytest.approx(1.0)
    # python-control takes -3 dB literally; ours is the half-power point 1/sqrt(2)
    drop = 20 * math.log10(1 / math.sqrt(2))
    assert res.bandwidth == pytest.approx(ct.bandwidth(res.closed[0, 0], drop), rel=1e-6)


def test_sampled_poles_and_bandwidth_approach_the_continuous_ones() -> None:
    kp, kv = 100.0, 20.0
    fast = an.joint_loop(kp, kv, ts=1e-5, delay=1)
    cont = an.joint_loop(kp, kv)
    wn, zeta = fast.dominant()
    assert wn == pytest.approx(10.0, rel=1e-3) and zeta == pytest.approx(1.0, rel=1e-3)
    assert fast.bandwidth == pytest.approx(cont.bandwidth, rel=1e-3)
    # eigenvalues of the sampled closed loop against python-control's own feedback
    res = an.joint_loop(kp, kv, ts=TS, delay=1)
    poles = ct.feedback(python_control_loop(kp, kv, TS, 1), 1).poles()
    np.testing.assert_allclose(np.sort_complex(res.poles), np.sort_complex(poles), atol=1e-12)


def test_alpha_locus_crosses_the_unit_circle_at_alpha_max() -> None:
    kp, kv = gains(10.0)
    res = an.joint_loop(kp, kv, ts=TS, delay=1)
    rho = np.max(np.abs(an.alpha_locus(kp, kv, [res.alpha_max], ts=TS, delay=1)))
    assert rho == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize(("kp", "kv"), [(-100.0, 20.0), (100.0, -20.0), (0.0, 20.0)])
def test_unstable_gains_are_flagged_not_given_margins(kp: float, kv: float) -> None:
    for ts, delay in ((None, 0), (TS, 1)):
        res = an.joint_loop(kp, kv, ts=ts, delay=delay)
        assert not res.stable
        assert res.gain_margin is None and res.alpha_max is None
        assert res.phase_margin is None and res.bandwidth is None
        assert any("UNSTABLE" in f for f in res.flags)


def test_alpha_beyond_alpha_max_is_unstable() -> None:
    kp, kv = gains(40.0)
    amax = an.joint_loop(kp, kv, ts=TS, delay=1).alpha_max
    res = an.joint_loop(kp, kv, alpha=1.05 * amax, ts=TS, delay=1)
    assert not res.stable and res.gain_margin is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": -1.0}, "alpha"),
        ({"alpha": math.nan}, "alpha"),
        ({"ts": 0.0}, "ts"),
        ({"ts": math.inf}, "ts"),
        ({"ts": TS, "delay": 0.5}, "delay"),
        ({"ts": TS, "delay": -1}, "delay"),
        ({"delay": 1}, "delay"),
    ],
)
def test_bad_loop_settings_raise(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        an.joint_loop(100.0, 20.0, **kwargs)


def test_nan_gain_raises() -> None:
    with pytest.raises(ValueError, match="kp"):
        an.joint_loop(math.nan, 20.0, ts=TS)
