"""The closed loop through the real plant FMU (fmpy), against closed forms and a
hand-written FMU2Slave loop."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
import scipy.linalg
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

import controllers as ctl
import fmu as fmu_pkg
from cosim import Diagram, Master, SimulationError
from cosim.block import Port
from cosim.fmu_block import FMUBlock
from cosim.scenario import fmu_parameters, load
from plant import Robot

H = 1e-3
KP, KV = 100.0, 20.0
Q_STAR = np.array([0.2, 0.3, -0.4, 0.5, 0.6, -0.7])
E0 = np.array([0.01, -0.008, 0.006, -0.01, 0.012, -0.015])


class Hold:
    """A constant set point: q_d = q*, qd_d = qdd_d = 0."""

    def __init__(self, q: np.ndarray, name: str = "traj") -> None:
        n = q.size
        self.name = name
        self.input_ports = ()
        self.output_ports = (Port("q_d", n), Port("qd_d", n), Port("qdd_d", n))
        self.sample_time = 0.0
        self.parameters = {}
        self._out = {"q_d": q.copy(), "qd_d": np.zeros(n), "qdd_d": np.zeros(n)}

    def reset(self, t0):
        pass

    def outputs(self, t, inputs):
        return self._out

    def update(self, t, inputs):
        pass


class NaNAt:
    """Passes u through, NaN in component 3 from t_nan on."""

    def __init__(self, n: int, t_nan: float, name: str = "fault") -> None:
        self.name = name
        self.t_nan = t_nan
        self.input_ports = (Port("u", n),)
        self.output_ports = (Port("y", n, ("u",)),)
        self.sample_time = 0.0
        self.parameters = {}
        self._out = {"y": np.zeros(n)}

    def reset(self, t0):
        pass

    def outputs(self, t, inputs):
        self._out["y"][:] = inputs["u"]
        if t >= self.t_nan - 1e-12:
            self._out["y"][2] = np.nan
        return self._out

    def update(self, t, inputs):
        pass


def ctc_diagram(robot: Robot, q0: np.ndarray, fault: float | None = None) -> Diagram:
    params = fmu_parameters(robot)
    params["q0"] = q0
    params["qd0"] = np.zeros(robot.dof)
    plant = FMUBlock(fmu_pkg.default_fmu(), name="plant", inputs=("tau",), parameters=params)
    outer = ctl.PDOuterLoop(np.full(6, KP), np.full(6, KV), name="outer")
    inner = ctl.InverseDynamicsInnerLoop(robot, name="inner")
    d = Diagram().add(Hold(Q_STAR), plant, outer, inner)
    for s in ("q_d", "qd_d", "qdd_d"):
        d.connect(f"traj.{s}", f"outer.{s}")
    d.connect("plant.q", "outer.q", "inner.q")
    d.connect("plant.qd", "outer.qd", "inner.qd")
    d.connect("outer.u", "inner.u")
    if fault is None:
        d.connect("inner.tau", "plant.tau")
    else:
        d.add(NaNAt(6, fault))
        d.connect("inner.tau", "fault.u")
        d.connect("fault.y", "plant.tau")
    return d


@pytest.fixture(scope="module")
def irb() -> Robot:
    return Robot.irb6620()


@pytest.fixture(scope="module")
def ctc_run(irb):
    d = ctc_diagram(irb, Q_STAR - E0)
    res = Master(d, H).run(1.0)
    d.blocks["plant"].close()
    return res


def test_schedule_reads_plant_state_before_the_controller(irb):
    d = ctc_diagram(irb, Q_STAR - E0)
    order = [(c.block, c.ports) for c in d.schedule()]
    blocks = [b for b, _ in order]
    assert blocks.index("plant") < blocks.index("outer") < blocks.index("inner")
    # The plant's feedthrough output qdd is settled after the controller's torque.
    last_plant = max(i for i, (b, _) in enumerate(order) if b == "plant")
    assert "qdd" in order[last_plant][1] and last_plant > blocks.index("inner")
    d.blocks["plant"].close()


def test_ctc_error_matches_sampled_linear_dynamics(ctc_run):
    # Exact model, constant set point: per joint, with the torque held over each step,
    # e'' = -(Kp e_k + Kv e'_k) (eq. 4.13 with a zero-order hold). Its exact discretisation:
    # x_{k+1} = (Phi - Gamma K) x_k, Phi = [[1, H], [0, 1]], Gamma = [H^2/2, H].
    e = Q_STAR - ctc_run["plant.q"]
    ed = -ctc_run["plant.qd"]
    Phi = np.array([[1.0, H], [0.0, 1.0]])
    Gam = np.array([[H * H / 2], [H]])
    A_d = Phi - Gam @ np.array([[KP, KV]])
    for j in range(6):
        x = np.array([E0[j], 0.0])
        pred = np.empty(e.shape[0])
        for k in range(e.shape[0]):
            pred[k] = x[0]
            x = A_d @ x
        assert np.max(np.abs(e[:, j] - pred)) <= 1e-3 * abs(E0[j]), j
    np.testing.assert_allclose(ed[0], 0.0, atol=1e-15)


def test_ctc_error_matches_continuous_error_dynamics(ctc_run):
    # eq. 4.14 with Kp = 100, Kv = 20 (critically damped, s = -10 double):
    # e(t) = e0 (1 + 10 t) exp(-10 t).
    t = ctc_run.time
    e = Q_STAR - ctc_run["plant.q"]
    A = np.array([[0.0, 1.0], [-KP, -KV]])
    for j in range(6):
        pred = np.array([(scipy.linalg.expm(A * tk) @ [E0[j], 0.0])[0] for tk in t[::50]])
        np.testing.assert_allclose(pred, E0[j] * (1 + 10 * t[::50]) * np.exp(-10 * t[::50]),
                                   rtol=1e-9, atol=1e-15)
        assert np.max(np.abs(e[::50, j] - pred)) <= 0.02 * abs(E0[j]), j


def test_master_equals_hand_written_fmu2slave_loop(irb, ctc_run):
    path = fmu_pkg.default_fmu()
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(str(path))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="hand")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    params = fmu_parameters(irb)
    params["q0"] = Q_STAR - E0
    params["qd0"] = np.zeros(6)
    names, values = [], []
    for key, val in params.items():
        arr = np.atleast_1d(np.asarray(val, dtype=float))
        keys = [key] if key in vr else [f"{key}[{i + 1}]" for i in range(arr.size)]
        names += keys
        values += arr.tolist()
    slave.setReal([vr[n] for n in names], values)
    slave.exitInitializationMode()
    q_vr = [vr[f"q[{i}]"] for i in range(1, 7)]
    qd_vr = [vr[f"qd[{i}]"] for i in range(1, 7)]
    tau_vr = [vr[f"tau[{i}]"] for i in range(1, 7)]
    outer = ctl.PDOuterLoop(np.full(6, KP), np.full(6, KV), name="outer")
    inner = ctl.InverseDynamicsInnerLoop(irb, name="inner")
    hold = Hold(Q_STAR)
    ref = hold.outputs(0.0, {})
    qs = []
    for k in range(ctc_run.time.size):
        t = k * H
        q = np.array(slave.getReal(q_vr))
        qd = np.array(slave.getReal(qd_vr))
        qs.append(q)
        u = outer.outputs(t, {**ref, "q": q, "qd": qd})["u"]
        tau = inner.outputs(t, {"u": u, "q": q, "qd": qd})["tau"]
        slave.setReal(tau_vr, list(tau))
        if k < ctc_run.time.size - 1:
            slave.doStep(currentCommunicationPoint=t, communicationStepSize=H)
    slave.terminate()
    slave.freeInstance()
    np.testing.assert_allclose(ctc_run["plant.q"], np.array(qs), rtol=0, atol=1e-12)


def test_nan_mid_run_stops_with_named_signal_and_partial_log(irb, tmp_path):
    d = ctc_diagram(irb, Q_STAR - E0, fault=0.25)
    with pytest.raises(SimulationError, match=r"fault\.y\[3\]") as info:
        Master(d, H).run(1.0)
    d.blocks["plant"].close()
    part = info.value.result
    assert part.error and "t = 0.25" in part.error
    assert part.time[-1] == pytest.approx(0.25)
    assert np.all(np.isfinite(part["plant.q"]))
    assert np.isnan(part["fault.y"][-1, 2]) and np.all(np.isfinite(part["fault.y"][:-1]))
    files = part.save(tmp_path)
    back = type(part).load_csv(files["csv"])
    np.testing.assert_array_equal(back["plant.q"], part["plant.q"])


def test_fmu_block_rejects_unknown_parameter_and_input():
    with pytest.raises(ValueError,
                       match=r"block 'plant': the FMU has no parameter 'lnk\[1\]\.mass'"):
        FMUBlock(fmu_pkg.default_fmu(), parameters={"lnk[1].mass": 1.0})
    with pytest.raises(ValueError, match=r"block 'plant': the FMU has no input 'torque'"):
        FMUBlock(fmu_pkg.default_fmu(), inputs=("torque",))
    with pytest.raises(ValueError, match="takes 6 values, got 2"):
        FMUBlock(fmu_pkg.default_fmu(), parameters={"q0": [0.0, 1.0]})
    with pytest.raises(ValueError, match="does not exist"):
        FMUBlock("no/such.fmu")


def test_fmu_block_ports_and_feedthrough_from_model_description():
    b = FMUBlock(fmu_pkg.default_fmu())
    ports = {p.name: p for p in b.output_ports}
    assert ports["q"].depends_on == () and ports["qd"].depends_on == ()
    # f_tip (the old name, an alias of moment_tip and force_tip) stays the default port;
    # the one-unit ports are there when asked for.
    assert set(ports["qdd"].depends_on) == {"f_tip", "tau"}
    assert {p.name: p.width for p in b.input_ports} == {"tau": 6, "f_tip": 6}
    split = FMUBlock(fmu_pkg.default_fmu(), inputs=("tau", "moment_tip", "force_tip"))
    assert set({p.name: p for p in split.output_ports}["qdd"].depends_on) == {
        "tau", "moment_tip", "force_tip"}
    assert ports["v_tip"].depends_on == () and ports["omega_tip"].depends_on == ()
    assert ports["q"].unit == "rad"


def test_scenario_run_writes_results(tmp_path):
    from cosim.runner import run_scenario

    sc = load("joint_actc_x1.5").with_changes(master={"duration": 0.5})
    res, rec = run_scenario(sc, tmp_path, plot=False, progress=False)
    for f in ("result.csv", "result.mat", "metadata.json", "summary.json"):
        assert (tmp_path / f).stat().st_size > 0
    assert rec["controller"] == "actc" and rec["mass_factor"] == 1.5
    err = res["traj.q_d"] - res["plant.q"]
    assert rec["rms_error_rad"] == pytest.approx(float(np.sqrt(np.mean(err**2))))
    assert ctypes.sizeof(ctypes.c_double) == 8
