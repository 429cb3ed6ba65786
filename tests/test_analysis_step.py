"""A small reference step through the sampled loop over the plant FMU (co-simulation,
fmpy FMU2Slave at 1 kHz) beside the exact linear prediction of the sampled loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import fsolve

import fmu
from cosim import analysis as an
from plant import Robot

KP, KV, TS = 100.0, 20.0, 1e-3


@pytest.fixture(scope="module")
def irb() -> Robot:
    return Robot.irb6620()


@pytest.fixture(scope="module")
def irb_fmu() -> Path:
    return fmu.default_fmu()


@pytest.mark.parametrize("alpha", [1.5, 0.5])
def test_cosimulated_step_matches_the_linear_prediction(irb, irb_fmu, alpha) -> None:
    cmp = an.step_prediction(irb_fmu, irb.scaled(alpha), kp=KP, kv=KV, ts=TS, delay=1,
                             step=0.01, duration=3.0, start="settled", robot=irb, alpha=alpha)
    assert cmp.run.first_saturation is None and not cmp.flags
    assert cmp.rel_error <= 0.02
    # oracle for the end of the run: the mismatched loop's new equilibrium, solved directly
    model = irb.scaled(alpha)
    q0 = an.default_pose(irb)
    ref = an.holding_reference(irb, model, q0, KP) + 0.01
    z = np.zeros(6)
    q_eq = fsolve(lambda q: an.ctc_law(model, q, z, ref, z, z, np.full(6, KP), np.full(6, KV))
                  - irb.gravity_torques(q), q0, xtol=1e-13)
    np.testing.assert_allclose(cmp.run.q[-1], q_eq, atol=1e-5)
    np.testing.assert_allclose(cmp.e_pred[-1], cmp.e_sim[-1], atol=0.02 * cmp.peak)
    # the per-joint ODE with a constant right-hand side misses the mismatch's gravity
    # stiffness (1 - alpha) M^-1 dg/dq, which is not small next to alpha Kp here
    assert cmp.rel_error_joint > 5 * cmp.rel_error


@pytest.mark.parametrize("alpha", [1.5, 0.5])
def test_step_through_the_cosimulation_master(irb, irb_fmu, alpha) -> None:
    cmp = an.step_prediction(irb_fmu, irb.scaled(alpha), kp=KP, kv=KV, ts=TS, delay=0,
                             step=0.01, duration=1.5, robot=irb, through="master")
    assert cmp.run.first_saturation is None and not cmp.flags
    assert cmp.rel_error <= 0.02
    # the master (Gauss-Seidel) is the delay-0 sampled loop, sample for sample
    model = irb.scaled(alpha)
    q0 = an.default_pose(irb)
    ref = an.holding_reference(irb, model, q0, KP) + 0.01
    a = an.simulate_ctc_master(irb_fmu, irb, model, kp=KP, kv=KV, ts=TS, q0=q0, q_d=ref,
                               duration=0.2)
    b = an.simulate_ctc(irb_fmu, model, kp=KP, kv=KV, ts=TS, q0=q0, q_d=ref, duration=0.2,
                        delay=0, robot=irb)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.tau, b.tau, rtol=1e-12, atol=1e-9)


def test_hold_start_with_gravity_mismatch_as_a_constant_disturbance(irb, irb_fmu) -> None:
    # released from gravity holding: (1 - alpha) M^-1 g acts as a constant disturbance, so
    # the error droops to e_ss ~ (1 - alpha)/alpha Kp^-1 M^-1 g beside the step
    alpha = 1.5
    cmp = an.step_prediction(irb_fmu, irb.scaled(alpha), kp=KP, kv=KV, ts=TS, delay=1,
                             step=0.01, start="hold", robot=irb, alpha=alpha)
    assert cmp.run.first_saturation is None
    assert cmp.rel_error <= 0.02
    assert cmp.peak > 0.02          # the droop, not the 0.01 step, sets the peak


def test_exact_model_prediction_is_exact_to_second_order(irb, irb_fmu) -> None:
    small = an.step_prediction(irb_fmu, irb, kp=KP, kv=KV, ts=TS, delay=1, step=0.01,
                               duration=0.5, robot=irb)
    smaller = an.step_prediction(irb_fmu, irb, kp=KP, kv=KV, ts=TS, delay=1, step=0.005,
                                 duration=0.5, robot=irb)
    assert small.rel_error <= 1e-3
    # the relative remainder of a linearisation halves with the step
    assert smaller.rel_error == pytest.approx(small.rel_error / 2, rel=0.1)


def test_fmu_loop_matches_the_core_loop(irb, irb_fmu) -> None:
    model = irb.scaled(1.5)
    q0 = an.default_pose(irb)
    ref = q0 + 0.02
    a = an.simulate_ctc(irb_fmu, model, kp=KP, kv=KV, ts=TS, q0=q0, q_d=ref, duration=0.3,
                        delay=1, robot=irb)
    b = an.simulate_ctc(irb, model, kp=KP, kv=KV, ts=TS, q0=q0, q_d=ref, duration=0.3,
                        delay=1)
    np.testing.assert_allclose(a.q, b.q, atol=1e-9)
    # one-sample delay: the first applied torque is the holding torque
    np.testing.assert_allclose(a.tau[0], irb.gravity_torques(q0), rtol=1e-12)


def test_saturation_is_flagged_where_the_prediction_stops(irb, irb_fmu) -> None:
    cmp = an.step_prediction(irb_fmu, irb, kp=KP, kv=KV, ts=TS, delay=1, step=0.5,
                             duration=0.5, robot=irb)
    assert cmp.run.first_saturation is not None
    t_sat, joint = cmp.run.first_saturation
    assert t_sat < 0.01 and 1 <= joint <= 6
    assert any("saturation" in f for f in cmp.flags)
    assert cmp.valid_until == pytest.approx(t_sat)
    assert np.all(np.abs(cmp.run.tau) <= irb.joint_limits.torque * (1 + 1e-12))


def test_bad_step_settings_raise(irb, irb_fmu) -> None:
    with pytest.raises(ValueError, match="start"):
        an.step_prediction(irb_fmu, irb, kp=KP, kv=KV, start="warm", robot=irb)
    with pytest.raises(ValueError, match=r"q_d\[3\].*outside the joint range"):
        an.step_prediction(irb_fmu, irb, kp=KP, kv=KV, step=[0, 0, 2.0, 0, 0, 0], robot=irb)
    with pytest.raises(ValueError, match="Gauss-Seidel"):
        an.step_prediction(irb_fmu, irb, kp=KP, kv=KV, delay=1, robot=irb, through="master")
    with pytest.raises(ValueError, match="needs `robot`"):
        an.step_prediction(irb_fmu, irb, kp=KP, kv=KV)
