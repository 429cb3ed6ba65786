"""The compiled AdaptiveCTC step against the numpy reference of the same law."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import AdaptiveCTC, JointSines
from controllers.adaptive import _adaptive_native
from plant import Robot


def test_the_kernel_is_built():
    assert _adaptive_native is not None, "controllers._adaptive_native was not built"

DT = 1e-3


def _inputs(robot: Robot, steps: int) -> list[dict[str, np.ndarray]]:
    """A closed-loop-like input sequence: the sines with a decaying, wiggling error."""
    traj = JointSines.irb6620_default()
    rng = np.random.default_rng(4)
    seq = []
    for k in range(steps):
        q_d, qd_d, qdd_d = traj.evaluate(k * DT)
        err = 0.02 * np.exp(-k * DT) * np.sin(3.0 * k * DT + np.arange(6))
        seq.append({"q_d": q_d, "qd_d": qd_d, "qdd_d": qdd_d, "q": q_d - err,
                    "qd": qd_d + 0.1 * err, "qdd": qdd_d + rng.normal(0, 0.05, 6)})
    return seq


@pytest.mark.parametrize("case", ["thesis", "scaled_sigma", "payload_matrix", "friction",
                                  "composite", "composite_tracking_friction"])
def test_native_step_equals_numpy_reference(case):
    robot = Robot.irb6620()
    kwargs = {}
    if case == "thesis":
        model, gamma = robot.scaled(1.5), 500.0
    elif case == "scaled_sigma":
        model = robot.scaled(0.5)
        gamma, kwargs = AdaptiveCTC.gamma_scaled(model.masses, 5.0), {"sigma": 0.3}
    elif case == "payload_matrix":
        model = robot.scaled(2.0).with_payload(30.0, [0.0, 0.0, 0.1], np.diag([0.2, 0.2, 0.1]))
        g = np.diag(AdaptiveCTC.gamma_scaled(model.mass_parameters, 3.0))
        gamma, kwargs = g + 0.1 * np.sqrt(np.outer(np.diag(g), np.diag(g))), {
            "adapt_payload": True}
    elif case == "composite":
        model, gamma = robot.scaled(2.0), 0.0
        kwargs = {"adaptation": "composite", "forgetting": 0.5, "ls_prior": 10.0}
    elif case == "composite_tracking_friction":
        model = robot.scaled(0.5)._replace(viscous=np.full(6, 5.0), coulomb=np.full(6, 2.0),
                                            armature=np.linspace(0.5, 2.0, 6))
        gamma = AdaptiveCTC.gamma_scaled(model.masses, 1.0)
        kwargs = {"adaptation": "composite", "ls_prior": 10.0}
    else:
        model = robot.scaled(1.5)._replace(viscous=np.full(6, 5.0), coulomb=np.full(6, 2.0),
                                            armature=np.linspace(0.5, 2.0, 6))
        gamma = AdaptiveCTC.gamma_scaled(model.masses, 5.0)
    m = model.mass_parameters[: 6 + (1 if kwargs.get("adapt_payload") else 0)]
    blocks = [AdaptiveCTC(model, 100.0, 20.0, gamma, 0.1 * m, 10 * m, native=nat, **kwargs)
              for nat in (True, False)]
    assert blocks[0].parameters["native"] and not blocks[1].parameters["native"]
    # the least-squares step (a 6x6 Cholesky solve and a gain update each sample) carries
    # round-off of order cond(S) eps from step to step: allow 1e-9 there
    rtol = 1e-9 if kwargs.get("adaptation") == "composite" else 1e-11
    for k, x in enumerate(_inputs(robot, 400)):
        outs = [b.outputs(k * DT, x) for b in blocks]
        np.testing.assert_allclose(outs[0]["tau"], outs[1]["tau"], rtol=rtol, atol=1e-9)
        np.testing.assert_allclose(outs[0]["m_hat"], outs[1]["m_hat"], rtol=rtol)
        for b in blocks:
            b.update(k * DT, x)
    est = [b.estimates for b in blocks]
    np.testing.assert_allclose(est[0], est[1], rtol=rtol)
    if kwargs.get("adaptation") == "composite":  # the least-squares gains agree too
        np.testing.assert_allclose(blocks[0].gain, blocks[1].gain, rtol=1e-9,
                                   atol=1e-12 * np.abs(blocks[1].gain).max())
    assert np.max(np.abs(est[0] - m) / m) > 1e-4, "the estimates moved"
    for b in blocks:
        b.reset(0.0)
    np.testing.assert_array_equal(blocks[0].estimates, blocks[1].estimates)


def test_native_errors_name_the_block():
    model = Robot.irb6620()
    a = AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.1 * model.masses, 10 * model.masses)
    x = {k: np.zeros(6) for k in ("q_d", "qd_d", "qdd_d", "q", "qd", "qdd")}
    x["q"] = np.array([0.0, np.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"block 'actc': input 'q'\[1\] is not finite"):
        a.outputs(0.0, x)
