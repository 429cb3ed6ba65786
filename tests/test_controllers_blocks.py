"""Every block alone on plain arrays: protocol shape, declared feedthrough against what
outputs() actually reads, clear errors for bad inputs and bad parameters."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import (
    AdaptiveCTC,
    InverseDynamicsInnerLoop,
    JointSensors,
    JointSines,
    PDGravity,
    PDOuterLoop,
    Port,
    QuinticWaypoints,
    SlotineLi,
    TorqueDrive,
    TorqueLimit,
)
from cosim.block import Block
from cosim.block import Port as CosimPort
from plant.robot import Robot

N = 6


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.irb6620()


def _blocks(robot):
    m = robot.masses
    return [
        JointSines.irb6620_default(),
        QuinticWaypoints([0.0, 1.0], [np.zeros(N), np.full(N, 0.3)]),
        PDOuterLoop(100.0, 20.0, dof=N),
        InverseDynamicsInnerLoop(robot.scaled(1.5)),
        AdaptiveCTC(robot.scaled(1.5), 100.0, 20.0, 500.0, 0.1 * m, 3 * m),
        SlotineLi(robot.scaled(1.5), 10.0, 500.0, AdaptiveCTC.gamma_scaled(m), 0.1 * m, 3 * m),
        TorqueLimit.for_robot(robot),
        PDGravity(robot, 1e4, 1e3),
        JointSensors(N),
        JointSensors(N, delay_steps=0, name="sensors0"),
        JointSensors(N, delay_steps=0, velocity="measured", noise_std=1e-3, name="sensors_m"),
        TorqueDrive(N),
        TorqueDrive(N, 50.0, order=2, name="drive2"),
    ]


def _inputs(block, rng):
    base = {"q": np.array([0.1, 0.4, -0.2, 0.3, 0.8, -0.1]), "q_d": np.array(
        [0.12, 0.38, -0.25, 0.33, 0.75, -0.05])}
    out = {}
    for p in block.input_ports:
        out[p.name] = base.get(p.name, rng.uniform(-1.0, 1.0, p.width) *
                               (2000.0 if p.name == "tau_in" else 1.0)).copy()
    return out


def test_protocol_and_port_fields(robot):
    assert [f for f in Port.__dataclass_fields__] == list(CosimPort.__dataclass_fields__)
    for b in _blocks(robot):
        assert isinstance(b, Block), b
        assert isinstance(b.name, str) and isinstance(b.parameters, dict)
        names = {p.name for p in b.input_ports}
        for p in b.output_ports:
            assert set(p.depends_on) <= names
        out = b.outputs(0.0, _inputs(b, np.random.default_rng(0)))
        assert out is b.outputs(0.1, _inputs(b, np.random.default_rng(1)))  # same dict
        assert set(out) == {p.name for p in b.output_ports}
        for p in b.output_ports:
            assert out[p.name].shape == (p.width,)


def test_feedthrough_as_declared(robot):
    rng = np.random.default_rng(5)
    for b in _blocks(robot):
        b.reset(0.0)
        x = _inputs(b, rng)
        ref = {k: v.copy() for k, v in b.outputs(0.3, x).items()}
        for port in b.input_ports:
            y = {k: v.copy() for k, v in x.items()}
            y[port.name] = y[port.name] + 0.05 * (1 + np.arange(port.width))
            out = b.outputs(0.3, y)
            readers_changed = []
            for op in b.output_ports:
                changed = not np.array_equal(out[op.name], ref[op.name])
                if port.name in op.depends_on:
                    readers_changed.append(changed)
                else:
                    assert not changed, (b.name, op.name, port.name)
            # an input declared as feedthrough must actually be read (a saturation flag
            # may not flip for a small change, so ask it of one output listing it)
            assert not readers_changed or any(readers_changed), (b.name, port.name)


@pytest.mark.parametrize("kind", ["width", "nan", "missing", "list"])
def test_bad_inputs_name_block_and_port(robot, kind):
    rng = np.random.default_rng(2)
    for b in _blocks(robot):
        if not b.input_ports:
            continue
        for port in b.input_ports:
            x = _inputs(b, rng)
            if kind == "width":
                x[port.name] = np.zeros(port.width + 1)
                pattern = rf"'{b.name}'.*'{port.name}'.*shape"
            elif kind == "nan":
                x[port.name][1] = np.nan
                pattern = rf"'{b.name}'.*'{port.name}'\[1\] is not finite"
            elif kind == "missing":
                del x[port.name]
                pattern = rf"'{b.name}'.*'{port.name}' is missing"
            else:
                x[port.name] = list(x[port.name])
                pattern = rf"'{b.name}'.*'{port.name}' must be a float64"
            read_by_outputs = any(port.name in op.depends_on for op in b.output_ports)
            call = b.outputs if read_by_outputs else b.update
            with pytest.raises(ValueError, match=pattern):
                call(0.0, x)


def test_width_one_input_is_not_broadcast(robot):
    b = PDOuterLoop(100.0, 20.0, dof=N)
    x = _inputs(b, np.random.default_rng(0))
    x["q"] = np.zeros(1)
    with pytest.raises(ValueError, match="'outer'.*'q'.*shape"):
        b.outputs(0.0, x)


def test_bad_parameters(robot):
    m = robot.masses
    model = robot.scaled(1.5)
    with pytest.raises(ValueError, match=r"kp\[2\] = -1.0 must be > 0"):
        PDOuterLoop([100, 100, -1, 100, 100, 100], 20.0)
    with pytest.raises(ValueError, match="kv"):
        PDOuterLoop(100.0, 0.0, dof=N)
    with pytest.raises(ValueError, match="give dof"):
        PDOuterLoop(100.0, 20.0)
    with pytest.raises(ValueError, match="omega_n"):
        PDOuterLoop.from_bandwidth(-1.0, 1.0, N)
    with pytest.raises(ValueError, match="positive definite"):
        AdaptiveCTC(model, 100.0, 20.0, -500.0, 0.1 * m, 3 * m)
    with pytest.raises(ValueError, match="positive definite"):
        AdaptiveCTC(model, 100.0, 20.0, np.diag([1, 1, 1, 1, 1, -1.0]), 0.1 * m, 3 * m)
    with pytest.raises(ValueError, match="symmetric"):
        AdaptiveCTC(model, 100.0, 20.0, np.eye(N) + np.eye(N, k=1), 0.1 * m, 3 * m)
    with pytest.raises(ValueError, match=r"m_min\[0\] = .* > m_max\[0\]"):
        AdaptiveCTC(model, 100.0, 20.0, 500.0, 3 * m, 0.1 * m)
    with pytest.raises(ValueError, match=r"m_min\[0\] = 0.0 must be > 0"):
        AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.0, 3 * m)
    with pytest.raises(ValueError, match="outside"):
        AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.1 * m, 1.2 * m)  # model is 1.5 m
    with pytest.raises(ValueError, match="sigma"):
        AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.1 * m, 3 * m, sigma=-1.0)
    with pytest.raises(ValueError, match="adapt_payload"):
        AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.1 * m, 3 * m, adapt_payload=True)
    with pytest.raises(ValueError, match="sample_time"):
        AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.1 * m, 3 * m, sample_time=0.0)
    with pytest.raises(ValueError, match="kv > 1/2"):
        AdaptiveCTC(model, 100.0, 0.4, 500.0, 0.1 * m, 3 * m)
    with pytest.raises(ValueError, match="Gamma must be positive definite"):
        SlotineLi(model, 10.0, 500.0, 0.0, 0.1 * m, 3 * m)
    with pytest.raises(ValueError, match="K_D"):
        SlotineLi(model, 10.0, -5.0, 1.0, 0.1 * m, 3 * m)
    with pytest.raises(ValueError, match=r"limits\[1\] = -5.0 must be > 0"):
        TorqueLimit([1.0, -5.0, 1.0])
    with pytest.raises(ValueError, match="kp"):
        PDGravity(robot, -1.0, 1.0)
    with pytest.raises(ValueError, match="plant.Robot"):
        InverseDynamicsInnerLoop("irb6620")  # type: ignore[arg-type]


def test_outer_loop_law_and_bandwidth():
    b = PDOuterLoop.from_bandwidth(10.0, 1.0, N)
    np.testing.assert_array_equal(b.kp, np.full(N, 100.0))
    np.testing.assert_array_equal(b.kv, np.full(N, 20.0))
    rng = np.random.default_rng(0)
    x = {k: rng.normal(size=N) for k in ("q_d", "qd_d", "qdd_d", "q", "qd")}
    u = b.outputs(0.0, x)["u"]
    np.testing.assert_allclose(u, x["qdd_d"] + 20 * (x["qd_d"] - x["qd"]) + 100 * (x["q_d"] -
                                                                                 x["q"]))


def test_inner_loop_is_M_u_plus_C(robot):
    model = robot.scaled(1.5)
    b = InverseDynamicsInnerLoop(model)
    rng = np.random.default_rng(0)
    x = {"u": rng.normal(size=N), "q": rng.normal(size=N), "qd": rng.normal(size=N)}
    tau = b.outputs(0.0, x)["tau"]
    ref = model.mass_matrix(x["q"]) @ x["u"] + model.bias_forces(x["q"], x["qd"])
    np.testing.assert_allclose(tau, ref, rtol=1e-10, atol=1e-9)


def test_torque_limit():
    b = TorqueLimit([10.0, 20.0, np.inf])
    out = b.outputs(0.0, {"tau_in": np.array([-15.0, 5.0, 1e9])})
    np.testing.assert_array_equal(out["tau"], [-10.0, 5.0, 1e9])
    np.testing.assert_array_equal(out["saturated"], [1.0, 0.0, 0.0])


def test_pd_gravity_holds_still(robot):
    b = PDGravity(robot, 1e4, 1e3)
    q = np.array([0.1, 0.4, -0.2, 0.3, 0.8, -0.1])
    tau = b.outputs(0.0, {"q_d": q, "qd_d": np.zeros(N), "q": q, "qd": np.zeros(N)})["tau"]
    np.testing.assert_allclose(tau, robot.gravity_torques(q), rtol=1e-12)
    # and the plant then does not move
    assert np.max(np.abs(robot.forward_dynamics(q, np.zeros(N), tau))) < 1e-9


def test_adaptive_masses_regressor_torque_is_model_torque(robot):
    # before adapting, tau = W(q, qd, u) m_model = the model's M u + C
    model = robot.scaled(1.5)
    m = robot.masses
    b = AdaptiveCTC(model, 100.0, 20.0, 500.0, 0.1 * m, 3 * m)
    rng = np.random.default_rng(4)
    x = {k: rng.normal(size=N) for k in ("q_d", "qd_d", "qdd_d", "q", "qd", "qdd")}
    tau = b.outputs(0.0, x)["tau"].copy()
    u = x["qdd_d"] + 20 * (x["qd_d"] - x["qd"]) + 100 * (x["q_d"] - x["q"])
    np.testing.assert_allclose(tau, model.inverse_dynamics(x["q"], x["qd"], u), rtol=1e-10,
                               atol=1e-8)
    np.testing.assert_array_equal(b.outputs(0.0, x)["m_hat"], model.masses)


def test_update_checks_its_inputs(robot):
    m = robot.masses
    for b in (AdaptiveCTC(robot, 100.0, 20.0, 500.0, 0.1 * m, 3 * m),
              SlotineLi(robot, 10.0, 500.0, 1.0, 0.1 * m, 3 * m)):
        rng = np.random.default_rng(3)
        x = _inputs(b, rng)
        b.outputs(0.0, x)
        if "qdd" in x:  # after outputs() at the same t only qdd is new to update()
            x["qdd"][2] = np.inf
            with pytest.raises(ValueError, match=rf"'{b.name}'.*'qdd'\[2\] is not finite"):
                b.update(0.0, x)
            x["qdd"][2] = 0.0
        x["q_d"][0] = np.nan  # update() at a new t checks everything
        with pytest.raises(ValueError, match=rf"'{b.name}'.*'q_d'\[0\] is not finite"):
            b.update(0.001, x)
        assert np.all(np.isfinite(b.estimates))
