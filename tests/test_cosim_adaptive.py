"""Issue 12 through the real FMU and master: the run metrics (settled window, per joint,
estimate ratios, divergence), the stability guard of the sampled update against the
measured boundary, Slotine-Li's inertia-scaled K_D, and the study's acceptance checks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from cosim.metrics import divergence, metrics
from cosim.runner import run_scenario
from cosim.scenario import build_diagram, load
from cosim.thesis import acceptance


def _run(name: str, **changes):
    sc = load(name)
    if changes:
        sc = sc.with_changes(**changes)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res, rec = run_scenario(sc, None, progress=False)
    return sc, res, rec, [str(w.message) for w in caught]


def test_recommended_actc_metrics_against_the_logs():
    sc, res, rec, _ = _run("joint_actc-recommended_x2", master={"duration": 4.0})
    err = res["traj.q_d"] - res["plant.q"]
    half = res.time >= 2.0
    assert rec["rms_error_settled_rad"] == pytest.approx(np.sqrt(np.mean(err[half] ** 2)))
    np.testing.assert_allclose(rec["rms_error_per_joint_rad"], np.sqrt(np.mean(err**2, 0)))
    assert rec["controller"] == "actc-recommended" and rec["diverged"] is False
    # every link's estimate at the truth (the plant's masses), from a model at x2
    np.testing.assert_allclose(rec["estimate_ratio"], 1.0, atol=1e-3)
    np.testing.assert_allclose(rec["final_masses"], res["actc.m_hat"][-1])
    _, _, ctc, _ = _run("joint_ctc_x2", master={"duration": 4.0})
    assert ctc["rms_error_settled_rad"] > 100 * rec["rms_error_settled_rad"]
    assert ctc["rms_error_rad"] > 10 * rec["rms_error_rad"]
    # the settled window is a parameter
    d, ctx = build_diagram(sc)
    d.blocks["plant"].close()
    late = metrics(sc, res, ctx, settled_from=3.5)
    assert late["rms_error_settled_rad"] == pytest.approx(
        np.sqrt(np.mean(err[res.time >= 3.5] ** 2)))
    with pytest.raises(ValueError, match="settled_from = 9.0 s must lie in the run"):
        metrics(sc, res, ctx, settled_from=9.0)


def test_too_high_gain_is_flagged_and_the_bound_predicts_the_boundary():
    """The guard's bound (frozen sampled loop, controllers.sampled_gain_limit) against
    the boundary measured in the closed loop: stable at 0.7x the bound, flagged diverged
    at 1.3x (the measured boundary, 12-14 for this case, lies within 30 %)."""
    name = "joint_actc-scaled_x2"  # gradient law, Gamma_i = gamma (2 m_i)^2
    d, ctx = build_diagram(load(name).with_changes(controller={"gamma": 1.0}))
    d.blocks["plant"].close()
    bound = ctx["gain_margin"]  # gamma at which the sampled update turns unstable
    assert 5.0 < bound < 30.0, bound
    _, _, below, w_below = _run(name, controller={"gamma": 0.7 * bound})
    _, _, above, w_above = _run(name, controller={"gamma": 1.3 * bound})
    assert not below["diverged"], below["divergence_reason"]
    # the bisection of sampled_gain_limit stops at 0.1 %
    assert below["stable_gain_margin"] == pytest.approx(1 / 0.7, rel=2e-3)
    assert not any("above the stable gain" in m for m in w_below)
    assert above["diverged"], above
    assert any("1.3x above the stable gain" in m for m in w_above), w_above
    assert above["rms_error_settled_rad"] > 2 * below["rms_error_settled_rad"]


def test_divergence_detector_on_signals():
    t = np.arange(0.0, 20.0, 1e-3)
    periodic = 1e-2 * np.sin(2 * np.pi * 0.25 * t)[:, None] * np.ones((1, 6))
    assert not divergence(t, periodic, None, None, None, 10.0)["diverged"]
    converging = periodic * np.exp(-t / 3.0)[:, None]
    assert not divergence(t, converging, None, None, None, 10.0)["diverged"]
    burst = converging.copy()
    burst[14000:15000] += 1e-2 * np.sin(2 * np.pi * 0.3 * t[14000:15000])[:, None]
    out = divergence(t, burst, None, None, None, 10.0)
    assert out["diverged"] and "rising" in out["divergence_reason"]
    chatter = converging + 1e-3 * np.sin(2 * np.pi * 40.0 * t)[:, None]
    out = divergence(t, chatter, None, None, None, 10.0)
    assert out["diverged"] and "oscillating at about" in out["divergence_reason"]
    lo, hi = np.full(6, 0.1), np.full(6, 10.0)
    est = np.ones((t.size, 6))
    est[12000:, 5] = 0.1
    out = divergence(t, converging, est, lo, hi, 10.0)
    assert out["diverged"] and "parameter 5 (80% of the settled window)" in out[
        "divergence_reason"]


def test_slotine_li_damping_scales_with_the_model_inertia():
    sc = load("joint_slotine-li_x2")
    d, ctx = build_diagram(sc)
    d.blocks["plant"].close()
    M = ctx["model"].mass_matrix(ctx["q0"])
    np.testing.assert_allclose(d.blocks["slotine"].K_D, 20.0 * np.diag(M), rtol=1e-12)
    assert ctx["model"].masses == pytest.approx(2.0 * ctx["plant"].masses)


def test_acceptance_checks_the_recommended_and_slotine_rows():
    def rec(ctrl, whole, settled, **kw):
        return {"study": "joint", "mass_factor": 2.0, "controller": ctrl, "rms_error_rad": whole,
                "rms_error_settled_rad": settled, "saturation_ratio": 0.0, "diverged": False,
                "estimate_ratio": [1.0] * 6} | kw
    recs = [rec("ctc", 2e-2, 2e-2), rec("actc", 1.5e-2, 1.5e-2),
            rec("actc-recommended", 1e-3, 1e-4, estimate_ratio=[2, 2, 1.0, 1.04, 0.96, 1.0]),
            rec("slotine-li", 1e-3, 3e-3)]
    checks = acceptance(recs)
    assert checks["joint x2: actc-recommended >= 10x below CTC (whole RMS)"]
    assert checks["joint x2: actc-recommended >= 100x below CTC (settled RMS)"]
    assert checks["joint x2: actc-recommended links 3-6 within 5% of the truth"]
    assert not checks["joint x2: slotine-li >= 10x below CTC (settled RMS)"]
    recs[2]["diverged"] = True
    recs[2]["estimate_ratio"][4] = 0.9
    checks = acceptance(recs)
    assert not checks["joint x2: actc-recommended did not diverge"]
    assert not checks["joint x2: actc-recommended links 3-6 within 5% of the truth"]


def test_payload_case_through_the_fmu():
    """The plant FMU carries the 150 kg payload (its parameters set from the scenario); the
    controller's model has none and estimates it: mass and CoM against the scenario's."""
    sc, res, rec, _ = _run("payload_payload-adaptive", master={"duration": 4.0})
    assert sc["plant"]["payload_mass"] == 150.0 and rec["study"] == "payload"
    assert rec["controller"] == "payload-adaptive" and not rec["diverged"]
    assert abs(rec["payload_mass_estimate"] - 150.0) < 0.05 * 150.0
    np.testing.assert_allclose(rec["payload_com_estimate_m"], sc["plant"]["payload_com"],
                               atol=0.01)
    assert rec["payload_consistent"]
    assert res["actc.pi_hat"].shape == (res.time.size, 10)


def test_joint_speed_and_range_against_the_datasheet_are_flagged():
    """A run's summary says how close the plant came to the robot's speed and position
    limits; the oracle is the trajectory's own closed-form velocity (an exact-model CTC run
    tracks it to ~1e-4 rad/s) and the datasheet limits of the IRB 6620."""
    from cosim.metrics import joint_limit_metrics
    from plant import JointLimits

    sc, res, rec, _ = _run("joint_ctc_x1", master={"duration": 1.0})
    d, ctx = build_diagram(sc)
    d.blocks["plant"].close()
    limits = ctx["robot"].joint_limits
    expected = np.max(np.abs(res["traj.qd_d"]), axis=0) / limits.velocity
    np.testing.assert_allclose(rec["speed_ratio_per_joint"], expected, rtol=1e-3)
    assert rec["speed_limit_exceeded"] is False and rec["position_limit_exceeded"] is False
    assert rec["position_excess_rad"] == [0.0] * 6

    class Slower:  # the same robot with half the speed of its fastest joint move, a range cut
        @property
        def joint_limits(self):
            pos = limits.position.copy()
            pos[2, 1] = float(np.min(res["plant.q"][:, 2]))
            return JointLimits(pos, np.max(np.abs(res["plant.qd"]), axis=0) / 2, limits.torque)

    out = joint_limit_metrics(Slower(), res)
    np.testing.assert_allclose(out["speed_ratio_per_joint"], 2.0, rtol=1e-12)
    assert out["speed_limit_exceeded"] and out["position_limit_exceeded"]
    span = float(np.max(res["plant.q"][:, 2]) - np.min(res["plant.q"][:, 2]))
    assert out["position_excess_rad"][2] == pytest.approx(span, rel=1e-12)
    assert out["position_excess_rad"][:2] == [0.0, 0.0]


def test_study_table_marks_a_run_over_its_speed_limit():
    from cosim.thesis import table

    base = {"study": "joint", "mass_factor": 0.5, "rms_error_rad": 1e-2, "max_error_rad": 2e-2,
            "rms_error_settled_rad": 1e-2,
            "tip_rms_error_m": None, "saturation_ratio": 0.0, "final_mass_error": 0.5}
    rows = table([base | {"controller": "ctc", "speed_ratio_per_joint": [0.5, None, 1.25]},
                  base | {"controller": "actc", "speed_ratio_per_joint": [0.5, None, 0.75]}])
    assert rows[0].endswith("| max speed / limit |")
    assert rows[2].endswith("| **1.25 (joint 3 over its limit)** |") and "| ctc |" in rows[2]
    assert rows[3].endswith("| 0.75 |")
