"""The native engine (cosim/core/native_engine.py, cosim/cpp/engine.cpp) against the Python
master, the reference: every shipped scenario, NaN stop, failing blocks, log_every and log
selection, streamed logs, SIGINT, mixed diagrams, and what engine="native" refuses.

The norm of "the same log": identical time arrays, identical NaN positions, and per logged
column max_k |native - python| <= 1e-12 * max_k |python| (relative to the column's scale;
an all-zero column must be exactly zero). Blocks called back in Python and the FMU called
through its C API are bit-identical by construction, and checked so where no native kernel
of cosim.native_kernels takes part.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import controllers as ctl
import fmu as fmu_pkg
from cosim import Diagram, Master, SimulationError, SimulationInterrupted, _engine
from cosim.block import Port
from cosim.engine import available
from cosim.fmu_block import FMUBlock
from cosim.result import ParquetLog, Result
from cosim.runner import run_scenario
from cosim.scenario import ScenarioError, build_diagram, check, fmu_parameters, load
from plant import Robot


def test_the_engine_is_built():
    """`pip install .` builds cosim.core._engine: a missing module is a failure, not a skip."""
    assert available()

SCENARIOS = sorted((Path(__file__).parents[1] / "cosim" / "scenarios").glob("*.toml"))
REL = 1e-12
H = 1e-3


def assert_same_log(a: Result, b: Result, exact: bool = False) -> None:
    """`a` (native) equals `b` (python) in the norm of the module docstring."""
    assert list(a.signals) == list(b.signals)
    np.testing.assert_array_equal(a.time, b.time)
    for key in b.signals:
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert x.shape == y.shape, key
        if exact:
            assert x.tobytes() == y.tobytes(), key
            continue
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=key)
        ok = np.isfinite(y)
        scale = np.where(ok, np.abs(y), 0.0).max(axis=0) if y.size else np.zeros(0)
        err = np.where(ok, np.abs(x - y), 0.0).max(axis=0) if y.size else np.zeros(0)
        assert np.all(err <= REL * scale), (key, err.max(), scale.max())


def both(build, t_end: float, *, t0: float = 0.0, step: float = H, sink_paths=None, **kw):
    """The run of a fresh diagram from `build()` under each engine: (native, python),
    results or the SimulationError / SimulationInterrupted raised. `build` returns the
    diagram, or (diagram, the scenario's log selection)."""
    out = []
    for i, engine in enumerate(("native", "python")):
        d = build()
        if isinstance(d, tuple):
            d, kw["log"] = d
        sink = ParquetLog(sink_paths[i], chunk_rows=7) if sink_paths else None
        try:
            out.append(Master(d, step, engine=engine, **kw).run(t_end, t0, log_to=sink))
        except (SimulationError, SimulationInterrupted) as exc:
            out.append(exc)
        finally:
            for blk in d.blocks.values():
                if isinstance(blk, FMUBlock):
                    blk.close()
    return out


def scenario_builder(sc):
    def build():
        d, ctx = build_diagram(sc)
        return d, ctx["log"]
    return build


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_every_shipped_scenario_gives_the_python_masters_log(path):
    sc = load(path).with_changes(master={"duration": 0.5})
    build = scenario_builder(sc)
    nat, ref = both(build, 0.5, log_every=sc["master"]["log_every"])
    assert nat.engine in ("native", "mixed") and ref.engine == "python"
    if path.stem.startswith("excitation_"):  # FourierTrajectory has its kernel
        assert nat.engine == "native"
    assert nat.time.size == 501
    assert_same_log(nat, ref)


@pytest.mark.parametrize("name", ["joint_ctc_x1", "ellipse_actc-recommended_x1"])
def test_two_scenarios_over_their_full_duration(name):
    sc = load(name)
    build = scenario_builder(sc)
    T = sc["master"]["duration"]
    nat, ref = both(build, T)
    assert nat.time.size == int(round(T / H)) + 1
    assert_same_log(nat, ref)


def test_multirate_controller_and_delay_chain_hold_their_outputs():
    """An ACTC updating every 5 steps (zero-order hold) and a 2-sample delay chain of
    UnitDelay blocks (Python blocks called back): the same log."""
    sc = load("joint_actc_x1").with_changes(
        controller={"sample_time": 0.005}, master={"duration": 0.3, "delay": 2})
    build = scenario_builder(sc)
    nat, ref = both(build, 0.3, log_every=2)
    assert "delay1.y" in ref.signals
    assert_same_log(nat, ref)


# ------------------------------------------------------------------ user Python blocks
class Source:
    """y = t, NaN from t_nan on."""

    def __init__(self, name="src", t_nan=np.inf):
        self.name, self.t_nan = name, t_nan
        self.input_ports = ()
        self.output_ports = (Port("y", 1),)
        self.sample_time = 0.0
        self.parameters = {}
        self._out = {"y": np.zeros(1)}

    def reset(self, t0):
        pass

    def outputs(self, t, inputs):
        self._out["y"][0] = np.nan if t >= self.t_nan - 1e-9 else t
        return self._out

    def update(self, t, inputs):
        pass


class FailingUpdate(Source):
    def __init__(self, t_fail):
        super().__init__("bad")
        self.t_fail = t_fail

    def update(self, t, inputs):
        if t >= self.t_fail - 1e-9:
            raise RuntimeError("update failed")


class Fresh:
    """Returns a fresh list each call (the master copies it into the bound array), and
    counts its updates in place in a second output (seen by consumers only through the
    bound array): y = [t, updates so far]."""

    def __init__(self, name="fresh", sample_time=0.0):
        self.name = name
        self.input_ports = (Port("u", 1),)
        self.output_ports = (Port("y", 1), Port("n", 1))
        self.sample_time = sample_time
        self.parameters = {}
        self._n = np.zeros(1)

    def reset(self, t0):
        self._n[:] = 0.0

    def outputs(self, t, inputs):
        return {"y": [t + inputs["u"][0]], "n": self._n}

    def update(self, t, inputs):
        self._n += 1.0  # in place: the bound array changes between outputs calls


class Scale:
    """tau_out = gain * tau (a user's block between the controller and the plant)."""

    def __init__(self, n, gain, name="scale"):
        self.name, self.gain = name, gain
        self.input_ports = (Port("tau", n),)
        self.output_ports = (Port("tau_out", n, ("tau",)),)
        self.sample_time = 0.0
        self.parameters = {"gain": gain}
        self._out = {"tau_out": np.zeros(n)}

    def reset(self, t0):
        pass

    def outputs(self, t, inputs):
        np.multiply(inputs["tau"], self.gain, out=self._out["tau_out"])
        return self._out

    def update(self, t, inputs):
        pass


def test_nan_between_logged_samples_is_kept_and_named_alike():
    nat, ref = both(lambda: Diagram().add(Source(t_nan=0.4)), 0.5, step=0.1, log_every=3)
    assert isinstance(nat, SimulationError) and isinstance(ref, SimulationError)
    assert str(nat) == str(ref) and "src.y[1] = nan is not finite at t = 0.4" in str(ref)
    np.testing.assert_allclose(nat.result.time, [0.0, 0.3, 0.4])
    assert_same_log(nat.result, ref.result, exact=True)


@pytest.mark.parametrize("every", [1, 3])
def test_failing_python_block_same_message_and_partial_log(every):
    nat, ref = both(lambda: Diagram().add(FailingUpdate(0.3)), 0.6, step=0.1,
                    log_every=every)
    assert isinstance(nat, SimulationError) and str(nat) == str(ref)
    assert "RuntimeError: update failed" in str(nat)
    assert isinstance(nat.__cause__, RuntimeError)
    assert nat.result.error == ref.result.error == str(ref)
    assert_same_log(nat.result, ref.result, exact=True)


def test_fresh_arrays_and_in_place_changes_are_seen_as_by_the_python_master():
    def build():
        d = Diagram().add(Source(), Fresh(), Fresh("slow", sample_time=0.3))
        d.connect("src.y", "fresh.u", "slow.u")
        return d
    nat, ref = both(build, 2.0, step=0.1)
    assert nat.engine == "mixed"
    assert ref["fresh.n"][-1, 0] == 20 and ref["slow.n"][-1, 0] == 7
    assert_same_log(nat, ref, exact=True)


class LateFresh:
    """Returns its own array for the first `switch` calls (bound by both masters), then a
    fresh one each call; the own array keeps changing in place meanwhile. The Python master
    checks the identity at every call, so the engine must too (not only in the first hits)."""

    def __init__(self, switch=10, name="late"):
        self.name, self.switch = name, switch
        self.input_ports = ()
        self.output_ports = (Port("y", 2),)
        self.sample_time, self.parameters = 0.0, {}
        self._own = np.zeros(2)
        self._calls = 0

    def reset(self, t0):
        self._own[:] = 0.0
        self._calls = 0

    def outputs(self, t, inputs):
        self._calls += 1
        if self._calls <= self.switch:
            self._own[:] = (t, -t)
            return {"y": self._own}
        return {"y": np.array([t, 10.0 * t])}  # the bound array: copied into it

    def update(self, t, inputs):
        pass


def test_block_switching_to_fresh_arrays_after_its_first_hits_is_followed():
    def build():
        # switches at step 10 and at step 9 (its 4th hit): after the first two hits
        d = Diagram().add(LateFresh(), LateFresh(switch=4, name="later"))
        d.blocks["later"].sample_time = 0.3
        return d
    nat, ref = both(build, 2.0, step=0.1)
    assert nat.engine == "mixed"
    np.testing.assert_allclose(ref["late.y"][-1], [2.0, 20.0])  # the fresh arrays were seen
    np.testing.assert_allclose(ref["late.y"][3], [0.3, -0.3])
    np.testing.assert_allclose(ref["later.y"][-1], [1.8, 18.0])
    assert_same_log(nat, ref, exact=True)


def test_engine_names_a_read_only_buffer():
    """An array the engine would write into, read-only: the message says so and names it."""
    eng = _engine.Engine(0.0, 0.1, 10, 1)
    ro = np.zeros(3)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match=r"signal blk\.y is a read-only numpy array .*"
                                         r"writes into it in place"):
        eng.add_signal(ro, ro, "blk.y")
    with pytest.raises(ValueError, match=r"signal blk\.y must be a C-contiguous float64 "
                                         r"numpy array of 1 dimension\(s\), got list"):
        eng.add_signal([0.0, 1.0], [], "blk.y")
    ok = np.zeros(3)
    i = eng.add_signal(ok, ok, "blk.y")
    log = np.zeros((4, 3))
    log.flags.writeable = False
    with pytest.raises(ValueError, match="the log buffer is a read-only numpy array"):
        eng.set_log(log, np.zeros(3), [i])


@pytest.fixture(scope="module")
def irb() -> Robot:
    return Robot.irb6620()


def ctc_with_user_block(robot, fmi=2, t_nan=None, gain=1.0):
    """The CTC loop of tests/test_cosim_fmu.py with a user's Python block (Scale, and a
    NaN source on the torque when t_nan is given) between controller and FMU."""
    q_star = np.array([0.2, 0.3, -0.4, 0.5, 0.6, -0.7])

    def build():
        params = fmu_parameters(robot)
        params["q0"] = q_star - 0.01
        params["qd0"] = np.zeros(6)
        plant = FMUBlock(fmu_pkg.default_fmu(fmi=fmi), name="plant", inputs=("tau",),
                         parameters=params)
        outer = ctl.PDOuterLoop(np.full(6, 100.0), np.full(6, 20.0), name="outer")
        inner = ctl.InverseDynamicsInnerLoop(robot, name="inner")
        d = Diagram().add(_Hold(q_star), plant, outer, inner, Scale(6, gain))
        for s in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{s}", f"outer.{s}")
        d.connect("plant.q", "outer.q", "inner.q")
        d.connect("plant.qd", "outer.qd", "inner.qd")
        d.connect("outer.u", "inner.u")
        d.connect("inner.tau", "scale.tau")
        if t_nan is None:
            d.connect("scale.tau_out", "plant.tau")
        else:
            d.add(_NaNAt(6, t_nan))
            d.connect("scale.tau_out", "fault.u")
            d.connect("fault.y", "plant.tau")
        return d
    return build


class _Hold:
    def __init__(self, q, name="traj"):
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


class _NaNAt:
    """Passes u through, NaN in component 3 from t_nan on (the FMU refuses the input)."""

    def __init__(self, n, t_nan, name="fault"):
        self.name, self.t_nan = name, t_nan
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


@pytest.mark.parametrize("fmi", [2, 3])
def test_mixed_diagram_with_a_user_block_both_fmi_versions(irb, fmi):
    nat, ref = both(ctc_with_user_block(irb, fmi, gain=0.9), 0.5)
    assert nat.engine == "mixed"
    assert {"scale.tau_out", "plant.q", "plant.qdd"} <= set(nat.signals)
    assert_same_log(nat, ref)


class CountingFMU(FMUBlock):
    """A user's FMUBlock subclass (counts its doSteps): called back, not replaced by the
    FMU kernel, so its override runs."""

    def update(self, t, inputs):
        self.steps = getattr(self, "steps", 0) + 1
        super().update(t, inputs)


def test_fmu_block_subclass_is_called_back(irb):
    plain = ctc_with_user_block(irb)
    plants = []

    def build():
        d = plain()
        old = d.blocks["plant"]
        sub = CountingFMU(old.path, name="plant", inputs=("tau",), parameters=old.parameters)
        old.close()
        d.blocks["plant"] = sub
        plants.append(sub)
        return d
    nat, ref = both(build, 0.1)
    assert nat.engine == "mixed" and [p.steps for p in plants] == [100, 100]
    assert_same_log(nat, ref, exact=True)


@pytest.mark.parametrize("fmi", [2, 3])
def test_fmu_refusing_a_nan_input_same_message_and_partial_log(irb, fmi):
    """The FMU called from C++ fails like FMUBlock (FMUError text, the failing instant
    logged with the bad signal named first)."""
    nat, ref = both(ctc_with_user_block(irb, fmi, t_nan=0.0305), 0.1, log_every=4)
    assert isinstance(nat, SimulationError) and isinstance(ref, SimulationError)
    assert str(nat) == str(ref)
    assert "fault.y[3] = nan" in str(nat) and "FMUError" in str(nat)
    assert type(nat.__cause__).__name__ == "FMUError"
    assert_same_log(nat.result, ref.result)


def test_controller_fed_a_nan_fails_alike(irb):
    """A NaN reaching the inverse-dynamics inner loop mid-instant: the controller block
    (native kernel or Python) refuses it with the same ValueError, the bad signal named
    first, the failing instant in the partial log."""
    q_star = np.array([0.2, 0.3, -0.4, 0.5, 0.6, -0.7])

    def build():
        params = fmu_parameters(irb)
        params["q0"] = q_star - 0.01
        params["qd0"] = np.zeros(6)
        plant = FMUBlock(fmu_pkg.default_fmu(), name="plant", inputs=("tau",),
                         parameters=params)
        outer = ctl.PDOuterLoop(np.full(6, 100.0), np.full(6, 20.0), name="outer")
        inner = ctl.InverseDynamicsInnerLoop(irb, name="inner")
        d = Diagram().add(_Hold(q_star), plant, outer, _NaNAt(6, 0.0105), inner)
        for s in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{s}", f"outer.{s}")
        d.connect("plant.q", "outer.q", "inner.q")
        d.connect("plant.qd", "outer.qd", "inner.qd")
        d.connect("outer.u", "fault.u")
        d.connect("fault.y", "inner.u")
        d.connect("inner.tau", "plant.tau")
        return d
    nat, ref = both(build, 0.05, log_every=2)
    assert isinstance(nat, SimulationError) and isinstance(ref, SimulationError), (nat, ref)
    assert str(nat) == str(ref) and "fault.y[3] = nan" in str(nat)
    assert type(nat.__cause__) is type(ref.__cause__)
    assert_same_log(nat.result, ref.result)


def test_diverging_plant_stops_alike():
    """The CTC loop driven unstable: the FMU discards the diverging step (its error
    status through the C API gives FMUBlock's message) and the partial logs agree."""
    sc = check({"controller": {"kp": 1e9, "kv": 1e5}, "limits": {"torque": False},
                "master": {"duration": 0.2}})
    build = scenario_builder(sc)
    nat, ref = both(build, 0.2)
    assert isinstance(nat, SimulationError) and isinstance(ref, SimulationError), (nat, ref)
    assert str(nat) == str(ref) and "fmi2DoStep failed" in str(nat)
    assert_same_log(nat.result, ref.result)


@pytest.mark.parametrize("log, every", [("connected", 7), (["inner.tau", "plant.p_tip"], 1),
                                        ("all", 13)])
def test_log_every_and_log_selection(irb, log, every):
    nat, ref = both(ctc_with_user_block(irb), 0.4, log=log, log_every=every)
    assert nat.time.size == 400 // every + 1
    assert_same_log(nat, ref)


def test_streamed_log_equals_the_python_masters(tmp_path):
    sc = load("ellipse_actc_x1").with_changes(master={"duration": 0.3})
    build = scenario_builder(sc)
    paths = [tmp_path / "native.parquet", tmp_path / "python.parquet"]
    nat, ref = both(build, 0.6, t0=0.3, log_every=3, sink_paths=paths)
    import pyarrow.parquet as pq

    assert [pq.ParquetFile(p).num_row_groups for p in paths] == [15, 15]
    assert nat.engine in ("native", "mixed")
    assert_same_log(nat, ref)
    assert not list(tmp_path.glob(".*"))


def test_streamed_nan_stop_keeps_the_same_partial_file(tmp_path):
    paths = [tmp_path / "native.parquet", tmp_path / "python.parquet"]
    nat, ref = both(lambda: Diagram().add(Source(t_nan=4.05)), 5.0, step=0.1 / 2,
                    log_every=2, sink_paths=paths)
    assert str(nat) == str(ref)
    assert_same_log(nat.result, ref.result, exact=True)


# ------------------------------------------------------------------ signals
class Clock:
    """y = t; sends itself `signum` at t_signal (a user's Ctrl-C, in process)."""

    def __init__(self, t_signal, signum):
        self.name, self.t_signal, self.signum = "clock", t_signal, signum
        self.input_ports, self.output_ports = (), (Port("y", 1),)
        self.sample_time, self.parameters = 0.0, {}
        self._out = {"y": np.zeros(1)}

    def reset(self, t0):
        pass

    def outputs(self, t, inputs):
        self._out["y"][0] = t
        return self._out

    def update(self, t, inputs):
        if abs(t - self.t_signal) < 1e-9:
            os.kill(os.getpid(), self.signum)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_from_a_python_block_stops_at_the_same_step(signum):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    nat, ref = both(lambda: Diagram().add(Clock(0.5, signum)), 10.0, step=0.1)
    assert isinstance(nat, SimulationInterrupted) and nat.signum == signum
    assert str(nat) == str(ref)
    assert_same_log(nat.result, ref.result, exact=True)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_sigint_during_a_long_run_stops_at_a_step_boundary():
    """A real SIGINT from another thread while the engine runs: SimulationInterrupted
    with a partial log that is the start of the full log."""
    T, every = 600.0, 100  # far longer than the 0.5 s before the signal, natively too
    sc = load("joint_ctc_x1").with_changes(master={"duration": T})
    d, ctx = build_diagram(sc)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        with pytest.raises(SimulationInterrupted, match="interrupted by SIGINT") as info:
            Master(d, H, log=ctx["log"], log_every=every, engine="native").run(T)
    finally:
        timer.cancel()
        d.blocks["plant"].close()
    part = info.value.result
    n = part.time.size
    assert 0 < n < 6001 and part.engine in ("native", "mixed")
    k = int(str(info.value).split("(step ")[1].split(" of")[0])
    assert (n - 1) * every < k <= n * every and str(info.value).endswith("of 600000)")
    # The same run, as long as the partial one, under the Python master: equal.
    d, ctx = build_diagram(sc)
    try:
        ref = Master(d, H, log=ctx["log"], log_every=every, engine="python").run(
            (n - 1) * every * H)
    finally:
        d.blocks["plant"].close()
    assert_same_log(part, ref)


# ------------------------------------------------------------------ engine choice
def test_engine_argument_is_checked_and_python_is_the_reference(irb):
    d = Diagram().add(Source())
    with pytest.raises(ValueError, match="engine must be 'auto', 'native' or 'python'"):
        Master(d, 0.1, engine="fast")
    with pytest.raises(TypeError, match="engine must be"):
        Master(d, 0.1, engine=None)
    assert Master(d, 0.1).engine == "auto"
    assert Master(d, 0.1, engine="python").run(1.0).engine == "python"
    assert Master(d, 0.1).run(1.0).engine == "mixed"  # a Python block, called back


def test_on_step_auto_runs_python_native_calls_it_at_every_step():
    seen = {"native": [], "python": [], "auto": []}
    res = {}
    for engine in seen:
        res[engine] = Master(Diagram().add(Source()), 0.1, engine=engine).run(
            1.0, on_step=lambda k, t, e=engine: seen[e].append((k, t)))
    assert seen["native"] == seen["python"] == seen["auto"] and len(seen["python"]) == 11
    assert res["auto"].engine == "python" and res["native"].engine == "mixed"


def test_native_refused_without_the_compiled_module():
    """engine="native" names what prevents it; auto falls back to the Python master."""
    code = (
        "import sys; sys.modules['cosim.core._engine'] = None\n"
        "import numpy as np\n"
        "from cosim import Diagram, Master, Constant\n"
        "from cosim.engine import EngineUnavailable\n"
        "d = Diagram().add(Constant([1.0]))\n"
        "print(Master(d, 0.1).run(1.0).engine)\n"
        "try:\n"
        "    Master(d, 0.1, engine='native').run(1.0)\n"
        "except EngineUnavailable as exc:\n"
        "    print('refused:', exc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).parents[1], check=True).stdout
    assert out.splitlines()[0] == "python"
    assert "refused: the native engine module cosim.core._engine is not built" in out


def test_scenario_field_and_cli_flag_choose_the_engine(tmp_path):
    with pytest.raises(ScenarioError, match=r"\[master\].engine = 'fast'; allowed values"):
        check({"master": {"engine": "fast"}})
    sc = check({"name": "e", "master": {"duration": 0.05, "engine": "python"}})
    res, _ = run_scenario(sc, tmp_path / "py", progress=False)
    assert json.loads((tmp_path / "py" / "metadata.json").read_text())["engine"] == "python"
    res2, _ = run_scenario(sc, tmp_path / "nat", progress=False, engine="native")
    meta = json.loads((tmp_path / "nat" / "metadata.json").read_text())
    assert meta["engine"] in ("native", "mixed") and res2.engine == meta["engine"]
    for key in res.signals:
        assert np.asarray(res2[key]).tobytes() == np.asarray(res[key]).tobytes() or \
            np.abs(np.asarray(res2[key]) - np.asarray(res[key])).max() <= \
            REL * np.abs(np.asarray(res[key])).max(), key
    path = tmp_path / "e.toml"
    path.write_text('name = "e"\n[master]\nduration = 0.05\n')
    proc = subprocess.run([sys.executable, "-m", "cosim", "run", str(path), "--out",
                           str(tmp_path / "cli"), "--engine", "python", "--quiet"],
                          capture_output=True, text=True, cwd="/")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "cli" / "metadata.json").read_text())["engine"] == "python"


def test_thesis_and_sweep_take_the_engine_flag(capsys):
    from cosim.cli import build_parser

    parser = build_parser()
    for cmd in (["thesis", "--out", "x"], ["sweep", "s.toml", "--out", "x"]):
        assert parser.parse_args(cmd).engine is None  # auto, or the scenario's own choice
        for engine in ("auto", "native", "python"):
            assert parser.parse_args([*cmd, "--engine", engine]).engine == engine
        with pytest.raises(SystemExit):
            parser.parse_args([*cmd, "--engine", "fast"])
        assert "invalid choice: 'fast'" in capsys.readouterr().err
        with pytest.raises(SystemExit):
            parser.parse_args([cmd[0], "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "--engine {auto,native,python}" in text and "python is the reference loop" in text


def test_study_task_runs_with_the_engine(tmp_path):
    """The study's run task (what `soacosim thesis --engine` hands each run, through run_study)
    runs its scenario with that engine: metadata.json says so. In process: the Dask path is
    covered by the sweep test below (CI time)."""
    from cosim.study import study_task

    for engine, expect in (("python", "python"), (None, "native")):
        res = study_task("joint_ctc_x1", str(tmp_path / str(engine)), False, 0.02, engine)
        assert res["status"] == "complete", res
        meta = json.loads((tmp_path / str(engine) / "joint_ctc_x1" / "metadata.json")
                          .read_text())
        assert meta["engine"] == expect


def test_sweep_cli_engine_reaches_every_run(tmp_path):
    """`soacosim sweep --engine python` on a real local Dask cluster: each kept run folder's
    metadata.json names the engine that ran (python, where the default runs native)."""
    (tmp_path / "e.toml").write_text('base = "joint_ctc_x1"\nname = "e"\n[set]\n'
                                     '"master.duration" = 0.02\n[grid]\n'
                                     '"controller.kp" = [100.0]\n')
    root = Path(__file__).parents[1]
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "cosim", "sweep", str(tmp_path / "e.toml"),
                           "--out", str(out), "--workers", "1", "--engine", "python",
                           "--keep-logs", "--no-plots", "--quiet", "--dashboard-address", ":0"],
                          capture_output=True, text=True, cwd=root, timeout=240)
    assert proc.returncode == 0, proc.stderr
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == 1
    for run in runs:
        assert json.loads((run / "metadata.json").read_text())["engine"] == "python", run
