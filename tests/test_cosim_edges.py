"""Edge cases of the master, results, scenarios and CLI (each once a reproduced bug)."""

from __future__ import annotations

import pickle
import shutil

import numpy as np
import pytest

import fmu as fmu_pkg
from cosim import Constant, Diagram, DiagramError, Master, Result, SimulationError, simulate
from cosim.block import Port
from cosim.cli import main
from cosim.fmu_block import FMUBlock
from cosim.scenario import ScenarioError, build_diagram, check, load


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


def test_nan_between_logged_samples_is_kept_and_named():
    with pytest.raises(SimulationError, match=r"src\.y\[1\] = nan is not finite at t = 0\.4") \
            as info:
        Master(Diagram().add(Source(t_nan=0.4)), 0.1, log_every=3).run(0.5)
    np.testing.assert_allclose(info.value.result.time, [0.0, 0.3, 0.4])


def test_update_failure_does_not_duplicate_the_logged_row():
    for every, expected in ((3, [0.0, 0.3]), (1, [0.0, 0.1, 0.2, 0.3])):
        with pytest.raises(SimulationError, match="update failed") as info:
            Master(Diagram().add(FailingUpdate(0.3)), 0.1, log_every=every).run(0.6)
        np.testing.assert_allclose(info.value.result.time, expected)


def test_simulation_error_pickles():
    res = Result(np.arange(3.0), {"a.y": np.ones((3, 1))})
    back = pickle.loads(pickle.dumps(SimulationError("boom", res)))
    assert str(back) == "boom" and back.result.signals["a.y"].shape == (3, 1)


def test_empty_and_log_free_diagrams():
    with pytest.raises(ValueError, match="the diagram has no blocks"):
        Master(Diagram(), 0.1)
    res = Master(Diagram().add(Constant([1.0])), 0.1, log="connected").run(0.3)
    assert res.time.size == 4 and res.signals == {}
    with pytest.raises(ValueError, match="log must be 'all', 'connected' or a list"):
        Master(Diagram().add(Source()), 0.1, log="src.y")


def test_simulate_passes_t0_and_rejects_unknown_keywords():
    res = simulate(Diagram().add(Source()), 1.0, 0.1, t0=0.5)
    np.testing.assert_allclose(res.time[[0, -1]], [0.5, 1.0])
    np.testing.assert_allclose(res["src.y"][:, 0], res.time)
    with pytest.raises(TypeError):
        simulate(Diagram().add(Source()), 1.0, 0.1, log_evry=5)
    with pytest.raises(ValueError, match="not a whole number of base steps"):
        Master(Diagram().add(Source()), 0.1).run(0.25)


def test_fmu_reset_failure_names_the_block_and_closes():
    b = FMUBlock(fmu_pkg.default_fmu(), parameters={"link[1].mass": -1.0})
    d = Diagram().add(b, Constant(np.zeros(6), name="zero"))
    d.connect("zero.y", "plant.tau")
    d.connect("zero.y", "plant.f_tip")
    with pytest.raises(SimulationError, match="block 'plant' failed to reset"):
        Master(d, 1e-3).run(0.01)
    b.close()  # no second exception from fmi2Terminate in the error state
    with pytest.raises(ValueError, match="no input 'tau_x'"):
        FMUBlock(fmu_pkg.default_fmu(), inputs="tau_x")
    assert [p.name for p in FMUBlock(fmu_pkg.default_fmu(), inputs="tau").input_ports] == ["tau"]
    with pytest.raises(ValueError, match=r"did you mean q0"):
        FMUBlock(fmu_pkg.default_fmu(), parameters={"q_0": np.zeros(6)})


def test_mat_names_stay_unique_and_csv_handles_no_rows(tmp_path):
    from scipy.io import loadmat

    res = Result(np.arange(2.0), {"a.b": np.ones((2, 2)), "a_b": 2 * np.ones((2, 1)),
                                  "signal.names": 3 * np.ones((2, 1)), "ü.q": np.zeros((2, 1))})
    mat = loadmat(res.save(tmp_path)["mat"])
    assert mat["a_b"].shape == (2, 2) and mat["a_b_2"][0, 0] == 2.0
    assert mat["signal_names_2"][0, 0] == 3.0 and "s___q" in mat
    empty = Result(np.empty(0), {"a.y": np.empty((0, 2))})
    back = Result.load_csv(empty.save(tmp_path / "e")["csv"])
    assert back.time.size == 0 and back["a.y"].shape == (0, 2)


def test_diagram_rejects_unusable_names():
    with pytest.raises(DiagramError, match="without '.', ','"):
        Diagram().add(Source(name="a.b"))
    with pytest.raises(DiagramError, match="without '.', ','"):
        Diagram().add(Source(name="a,b"))
    s = Source()
    s.output_ports = (Port("y", 1), Port("y", 2))
    with pytest.raises(DiagramError, match="two output ports named 'y'"):
        Diagram().add(s)


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"plant": {"payload_mass": -5.0}}, r"\[plant\]\.payload_mass must be >= 0"),
        ({"plant": {"h_internal": -1.0}}, r"\[plant\]\.h_internal must be >= 0"),
        ({"plant": {"viscous": [-1.0]}}, r"\[plant\]\.viscous must be >= 0"),
        ({"controller": {"kp": True}}, r"\[controller\]\.kp must be a number .* element 0 is "
                                       r"True"),
        ({"trajectory": {"period": -1.0}}, r"\[trajectory\]\.period must be > 0"),
        ({"trajectory": {"semi_axes": [0.3]}}, r"semi_axes must be two lengths > 0"),
        ({"limits": {"torque": ["a"]}}, r"\[limits\]\.torque must be .* element 0 is 'a'"),
        ({"limits": {"torque": [-1.0]}}, r"\[limits\]\.torque must be > 0"),
        ({"plant": {"start": ["a"]}}, r"\[plant\]\.start must be .* element 0 is 'a'"),
        ({"trajectory": {"waypoints": [[0.0], ["x"]]}}, r"\[trajectory\]\.waypoints must be"),
    ],
)
def test_more_bad_fields(raw, message):
    with pytest.raises(ScenarioError, match=message):
        check(raw)


def test_one_value_lists_broadcast_and_fmu_path_is_relative_to_the_scenario(tmp_path):
    sc = load("joint_ctc_x1").with_changes(controller={"kp": [100.0]}, limits={"torque": False})
    d, ctx = build_diagram(sc)
    assert "limit" not in d.blocks and ctx["torque_limits"] is None
    np.testing.assert_array_equal(d.blocks["outer"].kp, np.full(6, 100.0))
    d.blocks["plant"].close()
    with pytest.raises(ScenarioError, match=r"with_changes: \[master\] takes a dict"):
        sc.with_changes(master=5)
    sub = tmp_path / "sub"
    sub.mkdir()
    shutil.copy(fmu_pkg.default_fmu(), sub / "robot.fmu")
    (sub / "s.toml").write_text('[plant]\nfmu = "robot.fmu"\n[master]\nduration = 0.01\n')
    d, ctx = build_diagram(load(sub / "s.toml"))
    assert ctx["fmu"] == str(sub / "robot.fmu")
    d.blocks["plant"].close()


def test_cli_output_and_path_errors(tmp_path, capsys):
    assert main(["run", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "error" in capsys.readouterr().err
    taken = tmp_path / "file"
    taken.write_text("x")
    assert main(["run", "joint_ctc_x1", "--out", str(taken)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err
    assert main(["thesis", "--out", str(tmp_path / "t"), "--jobs", "0"]) == 2
