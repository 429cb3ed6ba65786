"""Master(algorithm="jacobi"): every block steps on the outputs of the previous
communication point (libcosim's fixed-step algorithm, fmpy.ssp.simulate_ssp), beside the
ordered (feedthrough-order) default. Oracles: closed forms worked by hand, and a loop over
the plant FMU written here with fmpy's FMU2Slave directly."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from test_cosim_diagram import Clock, Gain, Integrator

import fmu
from cosim import Diagram, Master
from cosim.core.diagram import DiagramError
from cosim.core.native_engine import EngineUnavailable, available
from cosim.core.protocol import Port
from cosim.fmu_block import FMUBlock


class Affine:
    """y = k u + b, direct feedthrough (test_cosim_diagram's Gain has no offset)."""

    def __init__(self, name: str, k: float, b: float) -> None:
        self.name, self.k, self.b = name, k, b
        self.input_ports = (Port("u", 1),)
        self.output_ports = (Port("y", 1, depends_on=("u",)),)
        self.sample_time = 0.0
        self.parameters = {"k": k, "b": b}
        self._out = {"y": np.zeros(1)}

    def reset(self, t0: float) -> None:
        pass

    def outputs(self, t, inputs):
        self._out["y"][0] = self.k * inputs["u"][0] + self.b
        return self._out

    def update(self, t, inputs):
        pass


def _chain() -> Diagram:
    d = Diagram().add(Clock(), Gain("g1", 2.0), Gain("g2", 3.0))
    return d.connect("clock.y", "g1.u").connect("g1.y", "g2.u")


def test_gain_chain_each_connection_one_step_late():
    # clock -> x2 -> x3: ordered g2(t_k) = 6 t_k; jacobi delays each feedthrough connection
    # by one step: g1(t_k) = 2 t_{k-1}, g2(t_k) = 6 t_{k-2}; t0 is the consistent point
    # (the ordered values), so the index stops at 0.
    h, t0, n = 0.1, 0.5, 10
    t = t0 + h * np.arange(n + 1)
    ordered = Master(_chain(), h, engine="python").run(t0 + n * h, t0)
    jacobi = Master(_chain(), h, algorithm="jacobi").run(t0 + n * h, t0)
    assert jacobi.engine == "python"
    late = lambda lag: t[np.maximum(np.arange(n + 1) - lag, 0)]  # noqa: E731
    np.testing.assert_allclose(ordered["g2.y"][:, 0], 6.0 * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jacobi["clock.y"][:, 0], t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jacobi["g1.y"][:, 0], 2.0 * late(1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(jacobi["g2.y"][:, 0], 6.0 * late(2), rtol=0, atol=1e-12)


def _feedback(gain: float, x0: float) -> Diagram:
    d = Diagram().add(Integrator("plant", x0), Gain("ctl", -gain))
    return d.connect("plant.y", "ctl.u").connect("ctl.y", "plant.u")


def test_cross_coupled_first_order_closed_form():
    # Integrator x' = u with u = -g y through a feedthrough gain. Ordered: x_{k+1} =
    # (1 - h g) x_k. Jacobi: the gain's output at t_k is -g x_{k-1}, so x_{k+1} = x_k -
    # h g x_{k-1} (x_{-1} = x_0 from the consistent t0): roots of r^2 - r + h g = 0.
    h, g, x0, n = 0.01, 20.0, 1.0, 200
    k = np.arange(n + 1)
    ordered = Master(_feedback(g, x0), h, engine="python").run(n * h)
    np.testing.assert_allclose(ordered["plant.y"][:, 0], x0 * (1 - h * g) ** k, rtol=1e-12)
    jacobi = Master(_feedback(g, x0), h, algorithm="jacobi").run(n * h)
    disc = np.sqrt(1 - 4 * h * g)
    r1, r2 = (1 + disc) / 2, (1 - disc) / 2
    # x_0 = x0, x_1 = x0 (1 - h g): c1 + c2 = x0, c1 r1 + c2 r2 = x0 (1 - h g)
    c1, c2 = np.linalg.solve([[1.0, 1.0], [r1, r2]], [x0, x0 * (1 - h * g)])
    np.testing.assert_allclose(jacobi["plant.y"][:, 0], c1 * r1 ** k + c2 * r2 ** k,
                               rtol=1e-9, atol=1e-12)
    assert not np.allclose(jacobi["plant.y"], ordered["plant.y"])


def test_algebraic_loop_runs_under_jacobi_only():
    # y1 = 0.5 y2 + 1, y2 = y1: an algebraic loop for the ordered master; under jacobi
    # each connection is a step late, y1_k = 0.5 y1_{k-2} + 1, which tends to 2.
    def loop() -> Diagram:
        d = Diagram().add(Affine("a", 0.5, 1.0), Gain("b", 1.0))
        return d.connect("a.y", "b.u").connect("b.y", "a.u")

    with pytest.raises(DiagramError, match="algebraic loop"):
        Master(loop(), 0.1)
    res = Master(loop(), 0.1, algorithm="jacobi").run(10.0)
    a = res["a.y"][:, 0]
    np.testing.assert_allclose(a[2:], 0.5 * res["b.y"][1:-1, 0] + 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(res["b.y"][1:, 0], a[:-1], rtol=0, atol=0)
    assert abs(a[-1] - 2.0) < 1e-12


def test_bad_algorithm_named():
    with pytest.raises(ValueError, match="algorithm must be 'ordered' or 'jacobi', got 'gs'"):
        Master(_chain(), 0.1, algorithm="gs")


@pytest.mark.skipif(not available(), reason="the native engine module is not built")
def test_native_engine_refuses_jacobi_auto_runs_python():
    with pytest.raises(EngineUnavailable, match="algorithm='jacobi'"):
        Master(_chain(), 0.1, engine="native", algorithm="jacobi").run(1.0)
    assert Master(_chain(), 0.1, algorithm="jacobi").run(1.0).engine == "python"


# ---------------------------------------------------------------- the plant FMU
KP, KD = 20.0, 2.0
Q_REF = np.array([0.3, -0.2, 0.4, 0.1, -0.3, 0.2])


class PD:
    """tau = KP (q_ref - q) - KD qd: direct feedthrough on both inputs."""

    name = "pd"
    input_ports = (Port("q", 6), Port("qd", 6))
    output_ports = (Port("tau", 6, depends_on=("q", "qd")),)
    sample_time = 0.0
    parameters: dict = {}

    def __init__(self) -> None:
        self._out = {"tau": np.zeros(6)}

    def reset(self, t0: float) -> None:
        pass

    def outputs(self, t, inputs):
        np.copyto(self._out["tau"], KP * (Q_REF - inputs["q"]) - KD * inputs["qd"])
        return self._out

    def update(self, t, inputs):
        pass


def _oracle(path: str, h: float, n: int) -> np.ndarray:
    """The jacobi loop by hand over fmpy's FMU2Slave: at t0 the consistent outputs (q0 and
    the torque on it); then at each point set the torque read at that point, doStep, read
    q and qd; the controller's torque of the next point is computed from these."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    vrs = lambda base: [vr[f"{base}[{i}]"] for i in range(1, 7)]  # noqa: E731
    unzip = extract(path)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    try:
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        q = np.array(slave.getReal(vrs("q")))
        qd = np.array(slave.getReal(vrs("qd")))
        tau = KP * (Q_REF - q) - KD * qd  # t0: the controller on the plant's q0
        log = [q]
        for k in range(n):
            slave.setReal(vrs("tau"), list(tau))
            slave.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            tau = KP * (Q_REF - q) - KD * qd  # from the previous point's q, qd
            q = np.array(slave.getReal(vrs("q")))
            qd = np.array(slave.getReal(vrs("qd")))
            log.append(q)
        slave.terminate()
        slave.freeInstance()
    finally:
        shutil.rmtree(unzip, ignore_errors=True)
    return np.array(log)


def _plant_loop() -> Diagram:
    d = Diagram().add(FMUBlock(fmu.default_fmu(), inputs=("tau",)), PD())
    return d.connect("plant.q", "pd.q").connect("plant.qd", "pd.qd").connect("pd.tau",
                                                                             "plant.tau")


def test_jacobi_equals_a_hand_written_fmu_loop_bit_for_bit():
    h, n = 1e-3, 300
    res = Master(_plant_loop(), h, algorithm="jacobi").run(n * h)
    want = _oracle(str(fmu.default_fmu()), h, n)
    assert np.array_equal(res["plant.q"], want), np.abs(res["plant.q"] - want).max()
    ordered = Master(_plant_loop(), h, engine="python").run(n * h)
    assert not np.array_equal(ordered["plant.q"], want)  # the oracle tells them apart


# ---------------------------------------------------------------- the shipped CTC loop
def _settled_rms(res, t_from: float) -> float:
    keep = res.time >= t_from
    e = res["traj.q_d"][keep] - res["plant.q"][keep]
    return float(np.sqrt(np.mean(e ** 2)))


def test_ctc_loop_under_jacobi(capsys):
    from cosim.scenario import SCENARIO_DIR, build_diagram, load

    sc = load(SCENARIO_DIR / "joint_ctc_x1.5.toml")
    step, t_end = sc["master"]["step"], 2.0
    runs = {}
    for algorithm in ("ordered", "jacobi"):
        d, _ = build_diagram(sc)
        runs[algorithm] = Master(d, step, algorithm=algorithm).run(t_end)
    assert runs["jacobi"].engine == "python"
    q_o, q_j = runs["ordered"]["plant.q"], runs["jacobi"]["plant.q"]
    assert np.array_equal(q_o[0], q_j[0])  # the same start
    # The torque reaches the plant a few steps late: q(t) moves off the ordered run's,
    # by far less than the tracking error itself.
    diff = np.abs(q_o - q_j).max()
    rms = {a: _settled_rms(r, 1.0) for a, r in runs.items()}
    with capsys.disabled():
        print(f"\njoint_ctc_x1.5, {t_end} s: settled RMS (t >= 1 s) ordered {rms['ordered']:.4e}"
              f" rad, jacobi {rms['jacobi']:.4e} rad; max |q_o - q_j| {diff:.3e} rad")
    assert 1e-9 < diff < 0.05
    assert np.isfinite(rms["jacobi"]) and rms["jacobi"] < 0.1


def test_scenario_master_algorithm_field():
    from cosim.scenario import SCENARIO_DIR, ScenarioError, load
    from cosim.studies.runner import run_scenario

    sc = load(SCENARIO_DIR / "joint_ctc_x1.5.toml")
    assert sc["master"]["algorithm"] == "ordered"
    with pytest.raises(ScenarioError, match=r"algorithm.*'gs'|'gs'.*algorithm"):
        sc.with_changes(master={"algorithm": "gs"})
    short = sc.with_changes(master={"duration": 0.05})
    res_o, _ = run_scenario(short, progress=False)
    res_j, _ = run_scenario(short.with_changes(master={"algorithm": "jacobi"}), progress=False)
    assert res_j.engine == "python"
    assert not np.array_equal(res_o["plant.q"], res_j["plant.q"])
