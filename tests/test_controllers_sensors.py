"""JointSensors and TorqueDrive alone against their closed forms (quantisation step, noise
variance, delay, difference velocity, filter and drive step responses), then in a diagram
through both masters."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
import scipy.stats

import controllers as ctl
from controllers import JointSensors, TorqueDrive, encoder_resolution
from cosim import Diagram, Master

T = 1e-3


def _run(block, qs, qds=None):
    """Feed rows of q (and qd) to the block one sample at a time; the outputs per sample."""
    block.reset(0.0)
    q_out, qd_out = [], []
    for k, q in enumerate(qs):
        x = {"q": np.asarray(q, float),
             "qd": np.zeros(len(q)) if qds is None else np.asarray(qds[k], float)}
        out = block.outputs(k * T, x)
        q_out.append(out["q_meas"].copy())
        qd_out.append(out["qd_meas"].copy())
        block.update(k * T, x)
    return np.array(q_out), np.array(qd_out)


# ------------------------------------------------------------------ sensors
def test_default_resolution_is_a_20_bit_encoder_through_100_to_1():
    r = 2 * math.pi / (2 ** 20 * 100)
    assert encoder_resolution() == r
    assert np.all(JointSensors(6).resolution == r)
    assert abs(r - 6.0e-8) < 1e-9
    s = JointSensors(2, counts_per_rev=2 ** 17, gear_ratio=[50, 200])
    assert np.allclose(s.resolution, [2 * math.pi / (2 ** 17 * 50),
                                      2 * math.pi / (2 ** 17 * 200)], rtol=1e-15)


def test_quantisation_step():
    r = 1e-3
    s = JointSensors(3, resolution=r, delay_steps=0, velocity="measured")
    q = np.random.default_rng(1).uniform(-3.0, 3.0, (2000, 3))
    qm, _ = _run(s, q)
    counts = qm / r
    assert np.max(np.abs(counts - np.rint(counts))) < 1e-9  # integer multiples of r
    assert np.max(np.abs(qm - q)) <= r / 2 * (1 + 1e-9)
    assert np.max(np.abs(qm - q)) > 0.45 * r  # and the error does reach about r/2
    # a slow ramp steps by exactly one count at a time
    ramp = np.linspace(0.0, 10 * r, 1001)[:, None] * np.ones(3)
    steps = np.diff(_run(s, ramp)[0][:, 0])
    assert set(np.round(steps / r).astype(int)) == {0, 1}


def test_ideal_sensors_pass_through_exactly():
    s = JointSensors(4, resolution=0.0, delay_steps=0, velocity="measured")
    rng = np.random.default_rng(3)
    q, qd = rng.normal(size=(50, 4)), rng.normal(size=(50, 4))
    qm, qdm = _run(s, q, qd)
    assert np.array_equal(qm, q) and np.array_equal(qdm, qd)


def test_noise_variance_within_chi2_bound_and_the_stream_is_seeded():
    n_samples, sig, sig_v = 100_000, 1e-4, 2e-2
    s = JointSensors(2, resolution=0.0, noise_std=sig, velocity_noise_std=sig_v,
                     delay_steps=0, velocity="measured", seed=7)
    q = np.tile([0.3, -0.2], (n_samples, 1))
    qm, qdm = _run(s, q)
    lo, hi = scipy.stats.chi2.ppf([1e-6, 1 - 1e-6], n_samples - 1) / (n_samples - 1)
    for err, sd in ((qm - q, sig), (qdm, sig_v)):
        for j in range(2):
            ratio = np.var(err[:, j], ddof=1) / sd ** 2
            assert lo < ratio < hi, (ratio, lo, hi)
    again, _ = _run(s, q[:100])  # reset restarts the stream
    assert np.array_equal(again, qm[:100])
    same = JointSensors(2, resolution=0.0, noise_std=sig, velocity_noise_std=sig_v,
                        delay_steps=0, velocity="measured", seed=7)
    other = JointSensors(2, resolution=0.0, noise_std=sig, velocity_noise_std=sig_v,
                         delay_steps=0, velocity="measured", seed=8)
    assert np.array_equal(_run(same, q[:100])[0], qm[:100])
    assert not np.array_equal(_run(other, q[:100])[0], qm[:100])


@pytest.mark.parametrize("n", [1, 3])
def test_delay_a_ramp_comes_out_n_samples_late(n):
    q0 = np.array([0.5, -1.0])
    s = JointSensors(2, resolution=0.0, delay_steps=n, velocity="measured", q0=q0,
                     qd0=[0.1, 0.2])
    assert all(p.depends_on == () for p in s.output_ports)  # state only
    ramp = np.arange(40)[:, None] * np.array([0.01, -0.02])
    qm, qdm = _run(s, ramp, 2 * ramp)
    assert np.array_equal(qm[n:], ramp[:-n]) and np.array_equal(qdm[n:], 2 * ramp[:-n])
    assert np.array_equal(qm[:n], np.tile(q0, (n, 1)))
    assert np.array_equal(qdm[:n], np.tile([0.1, 0.2], (n, 1)))


def test_feedthrough_without_delay():
    d = {p.name: p.depends_on for p in JointSensors(2, delay_steps=0).output_ports}
    assert d == {"q_meas": ("q",), "qd_meas": ("q",)}
    d = {p.name: p.depends_on for p in
         JointSensors(2, delay_steps=0, velocity="measured").output_ports}
    assert d == {"q_meas": ("q",), "qd_meas": ("qd",)}


def test_difference_velocity_of_a_quantised_ramp():
    r, v = 1e-4, 0.37  # 3.7 counts per sample
    s = JointSensors(1, resolution=r, delay_steps=0, velocity="difference")
    ramp = (v * T * np.arange(2001))[:, None]
    qm, qdm = _run(s, ramp)
    Q = np.rint(ramp / r) * r
    assert np.array_equal(qm, Q)
    assert qdm[0, 0] == 0.0  # no earlier sample: qd0
    assert np.allclose(qdm[1:], np.diff(Q, axis=0) / T, rtol=0, atol=1e-12)
    # each difference is a whole number of counts per sample, 3 or 4 here, averaging v
    assert set(np.rint(qdm[1:, 0] * T / r).astype(int)) == {3, 4}
    assert abs(qdm[1:, 0].mean() - v) < r / T / 2000 * 1.01


def test_filtered_velocity_step_response_is_one_minus_one_minus_alpha_to_the_k():
    fc, v = 50.0, 0.8
    s = JointSensors(1, resolution=0.0, delay_steps=0, velocity="filtered", cutoff_hz=fc)
    alpha = 1 - math.exp(-2 * math.pi * fc * T)
    assert s.alpha == pytest.approx(alpha, rel=1e-15)
    ramp = (v * T * np.arange(300))[:, None]  # its difference is a step from 0 to v at k=1
    _, qdm = _run(s, ramp)
    k = np.arange(300)
    assert np.allclose(qdm[:, 0], v * (1 - (1 - alpha) ** k), rtol=0, atol=1e-12)


def test_sensor_parameters_are_checked():
    with pytest.raises(ValueError, match="cutoff_hz"):
        JointSensors(2, velocity="filtered")
    with pytest.raises(ValueError, match="cutoff_hz = 10.0 needs velocity"):
        JointSensors(2, cutoff_hz=10.0)
    with pytest.raises(ValueError, match="velocity must be one of"):
        JointSensors(2, velocity="observer")
    with pytest.raises(ValueError, match="delay_steps"):
        JointSensors(2, delay_steps=-1)
    with pytest.raises(ValueError, match="either resolution or counts_per_rev"):
        JointSensors(2, resolution=1e-6, counts_per_rev=4096)
    with pytest.raises(ValueError, match=r"noise_std\[1\] = -1.0 must be >= 0"):
        JointSensors(2, noise_std=[0.0, -1.0])
    with pytest.raises(ValueError, match="gear_ratio must be > 0"):
        JointSensors(2, gear_ratio=0.0)
    with pytest.raises(ValueError, match="sample_time > 0"):
        JointSensors(2, sample_time=0.0)


# ------------------------------------------------------------------ drive
def _drive_step(d, steps, u=1.0):
    d.reset(0.0)
    x = {"tau_cmd": np.full(d.dof, u)}
    out = []
    for k in range(steps):
        out.append(d.outputs(k * T, x)["tau"].copy())
        d.update(k * T, x)
    return np.array(out)


def test_first_order_drive_step_is_one_minus_a_to_the_k():
    f = np.array([100.0, 300.0, 1000.0])
    d = TorqueDrive(3, f)
    a = np.exp(-2 * np.pi * f * T)
    tau = _drive_step(d, 200)
    k = np.arange(200)[:, None]
    assert np.allclose(tau, 1 - a ** k, rtol=0, atol=1e-14)
    assert d.output_ports[0].depends_on == ()


@pytest.mark.parametrize("zeta", [0.3, 1 / math.sqrt(2), 1.0])
def test_second_order_drive_step_against_scipy_and_the_continuous_response(zeta):
    f, steps = 60.0, 300
    w = 2 * math.pi * f
    tau = _drive_step(TorqueDrive(2, f, order=2, damping=zeta), steps)
    A, B = np.array([[0, 1], [-w * w, -2 * zeta * w]]), np.array([[0], [w * w]])
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, np.array([[1.0, 0.0]]),
                                                    np.zeros((1, 1))), T, method="zoh")
    _, y, _ = scipy.signal.dlsim((Ad, Bd, Cd, Dd, T), np.ones(steps))
    assert np.allclose(tau[:, 0], y[:, 0], rtol=0, atol=1e-12)
    assert np.array_equal(tau[:, 0], tau[:, 1])
    t = T * np.arange(steps)  # the continuous step response at the sampling instants
    if zeta < 1:
        wd = w * math.sqrt(1 - zeta ** 2)
        cont = 1 - np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                            * np.sin(wd * t))
    else:
        cont = 1 - np.exp(-w * t) * (1 + w * t)
    assert np.allclose(tau[:, 0], cont, rtol=0, atol=1e-12)


def test_drive_starts_at_tau0_and_its_parameters_are_checked():
    d = TorqueDrive(2, 200.0, tau0=[5.0, -3.0])
    assert np.array_equal(_drive_step(d, 1, u=0.0)[0], [5.0, -3.0])
    with pytest.raises(ValueError, match="order must be 1 or 2"):
        TorqueDrive(2, order=3)
    with pytest.raises(ValueError, match=r"bandwidth_hz\[0\] = 0.0 must be > 0"):
        TorqueDrive(2, 0.0)
    with pytest.raises(ValueError, match="damping must be > 0"):
        TorqueDrive(2, order=2, damping=0.0)


# ------------------------------------------------------------------ in a diagram
def _diagram():
    traj = ctl.JointSines.irb6620_default()
    sens = JointSensors(6, noise_std=1e-5, velocity_noise_std=1e-3, delay_steps=2,
                        velocity="filtered", cutoff_hz=80.0, seed=3)
    sens0 = JointSensors(6, resolution=1e-4, delay_steps=0, name="sensors0")
    drive = TorqueDrive(6, 150.0, order=2)
    d = Diagram().add(traj, sens, sens0, ctl.PDOuterLoop(100.0, 20.0, dof=6), drive)
    d.connect("traj.q_d", "sensors.q", "sensors0.q", "outer.q_d")
    d.connect("traj.qd_d", "sensors.qd", "sensors0.qd", "outer.qd_d")
    d.connect("traj.qdd_d", "outer.qdd_d")
    d.connect("sensors.q_meas", "outer.q").connect("sensors0.qd_meas", "outer.qd")
    d.connect("outer.u", "drive.tau_cmd")
    return d, traj, sens


def test_blocks_in_a_diagram_both_engines_give_the_same_log():
    d, traj, sens = _diagram()
    ref = Master(d, T, engine="python").run(0.5)
    mixed = Master(d, T, engine="auto").run(0.5)
    assert ref.engine == "python" and mixed.engine in ("mixed", "native")
    for key in ("sensors.q_meas", "sensors.qd_meas", "sensors0.qd_meas", "drive.tau",
                "outer.u"):
        assert np.max(np.abs(ref[key] - mixed[key])) <= 1e-12, key
    # the master ran the sensors exactly as the block alone on the same inputs
    qs = [traj.evaluate(k * T)[0] for k in range(501)]
    qds = [traj.evaluate(k * T)[1] for k in range(501)]
    qm, qdm = _run(sens, qs, qds)
    assert np.array_equal(ref["sensors.q_meas"], qm)
    assert np.array_equal(ref["sensors.qd_meas"], qdm)
