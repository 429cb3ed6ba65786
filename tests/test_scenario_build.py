"""Building a diagram from a scenario: one factory per kind of controller, one wiring for all
of them, and a run that checks and builds its scenario once."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.scenario import SCHEMA, build_diagram, load, robot_of, schema
from cosim.scenario import controllers as factories
from cosim.scenario.build import wire

# one shipped scenario of every kind of controller
KINDS = {"ctc": "joint_ctc_x1.5", "actc": "joint_actc_x1.5",
         "payload-adaptive": "payload_payload-adaptive", "slotine": "joint_slotine-li_x1.5",
         "pd": "joint_pd_x1"}


def test_every_controller_type_has_a_factory():
    types = SCHEMA["controller"]["type"][2]
    kinds = {factories.kind_of({"type": t, "estimate": "masses"}) for t in types}
    assert kinds | {"payload-adaptive"} == set(factories.FACTORIES) == set(KINDS)
    assert factories.kind_of({"type": "actc", "estimate": "payload"}) == "payload-adaptive"
    assert {factories.kind_of(load(name)["controller"]) for name in KINDS.values()} == set(KINDS)


def _fed(d, block: str) -> dict[str, str]:
    """input port of `block` -> the signal that feeds it."""
    return {c.dst_port: f"{c.src_block}.{c.src_port}" for c in d.connections
            if c.dst_block == block}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_kind_is_wired_alike(kind):
    """Trajectory and measurements into the controller, its torque through the limit into
    the plant; every controller input connected."""
    d, ctx = build_diagram(load(KINDS[kind]))
    try:
        ctrl = [b for name, b in d.blocks.items() if name not in ("traj", "plant", "limit")]
        assert ctrl
        for b in ctrl:
            fed = _fed(d, b.name)
            assert set(fed) == {p.name for p in b.input_ports}
            for port, src in fed.items():
                if port in ("q_d", "qd_d", "qdd_d"):
                    assert src == f"traj.{port}"
                elif port in ("q", "qd", "qdd"):
                    assert src == f"plant.{port}"
        assert _fed(d, "plant") == {"tau": "limit.tau"}
        assert _fed(d, "limit")["tau_in"].split(".")[0] in {b.name for b in ctrl}
        assert ctx["log"][0] == "limit.saturated"
    finally:
        d.blocks["plant"].close()


def test_delays_sit_between_the_controller_and_the_limit():
    d, _ = build_diagram(load("joint_ctc_x1").with_changes(master={"delay": 2}))
    try:
        assert _fed(d, "limit") == {"tau_in": "delay2.y"}
        assert _fed(d, "delay2") == {"u": "delay1.y"}
        assert _fed(d, "delay1") == {"u": "inner.tau"}
    finally:
        d.blocks["plant"].close()


def test_the_wiring_takes_any_factory_answer():
    """A factory's blocks are fed by their port names; links join its own blocks."""
    from controllers import InverseDynamicsInnerLoop, JointSines, PDOuterLoop
    from cosim import Constant

    robot = robot_of(load("joint_ctc_x1"))
    traj = JointSines.irb6620_default()
    plant = Constant(np.zeros(6), name="plant")  # a stand-in: only its name is wired here
    blocks = factories.ControllerBlocks(
        (PDOuterLoop(np.full(6, 100.0), np.full(6, 20.0), name="outer"),
         InverseDynamicsInnerLoop(robot, name="inner")), "inner.tau",
        links=(("outer.u", "inner.u"),))
    d = wire(traj, plant, blocks)
    assert [str(c) for c in d.connections] == [
        "traj.q_d -> outer.q_d", "traj.qd_d -> outer.qd_d", "traj.qdd_d -> outer.qdd_d",
        "plant.q -> outer.q", "plant.q -> inner.q", "plant.qd -> outer.qd",
        "plant.qd -> inner.qd", "outer.u -> inner.u", "inner.tau -> plant.tau"]
    assert list(d.blocks) == ["traj", "plant", "outer", "inner"]


def test_the_guard_is_computed_once_and_carried_in_the_context(monkeypatch):
    import controllers as ctl

    calls = []
    real = ctl.sampled_gain_limit

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(ctl, "sampled_gain_limit", counting)
    factories._GUARDS.clear()
    sc = load("joint_actc_x1.5").with_changes(master={"duration": 0.01})
    from cosim.studies.runner import run_scenario

    _, rec = run_scenario(sc, progress=False)
    assert len(calls) == 1
    assert rec["stable_gain_margin"] == pytest.approx(next(iter(factories._GUARDS.values())))


def test_a_run_checks_its_scenario_once(monkeypatch):
    """The engine override replaces one field; the scenario is not checked again."""
    sc = load("joint_ctc_x1").with_changes(master={"duration": 0.01})
    assert sc.with_engine("python") == sc.with_changes(master={"engine": "python"})
    bare = schema.Scenario(sc.data, sc.path)  # checked data without its given fields
    assert bare.with_engine("python") == bare.with_changes(master={"engine": "python"})
    with pytest.raises(schema.ScenarioError, match=r"\[master\]\.engine = 'fast'; allowed"):
        sc.with_engine("fast")
    from cosim.studies import runner

    checks = []
    monkeypatch.setattr(schema, "check", lambda *a, **k: checks.append(a))
    res, _ = runner.run_scenario(sc, progress=False, engine="python")
    assert checks == [] and res.engine == "python"


# ------------------------------------------------------------------ [sensors] and [drive]
def test_sensors_and_drive_sit_in_the_loop_when_their_sections_are_given():
    sc = load("joint_ctc_x1").with_changes(master={"delay": 1}, sensors={}, drive={})
    assert sc["sensors"]["enabled"] and sc["drive"]["enabled"]
    d, _ = build_diagram(sc)
    try:
        assert _fed(d, "sensors") == {"q": "plant.q", "qd": "plant.qd"}
        for b in ("outer", "inner"):
            fed = _fed(d, b)
            assert fed["q"] == "sensors.q_meas" and fed["qd"] == "sensors.qd_meas"
        assert _fed(d, "delay1") == {"u": "inner.tau"}
        assert _fed(d, "drive") == {"tau_cmd": "delay1.y"}
        assert _fed(d, "limit") == {"tau_in": "drive.tau"}
        assert d.blocks["sensors"].sample_time == d.blocks["drive"].sample_time == 1e-3
    finally:
        d.blocks["plant"].close()
    off = load("joint_ctc_x1").with_changes(sensors={"enabled": False, "noise_std": 1.0})
    d, _ = build_diagram(off)
    try:
        assert "sensors" not in d.blocks and "drive" not in d.blocks
    finally:
        d.blocks["plant"].close()


def test_a_shipped_loop_with_default_sensors_differs_and_without_them_is_unchanged():
    from cosim.studies.pool import scenario_hash
    from cosim.studies.runner import run_scenario

    base = load("joint_actc-recommended_x1.5").with_changes(master={"duration": 0.5})
    ideal, rec = run_scenario(base, progress=False)
    off, _ = run_scenario(base.with_changes(sensors={"enabled": False},
                                            drive={"enabled": False}), progress=False)
    assert np.array_equal(ideal.columns()[1], off.columns()[1])
    assert ideal.columns()[0] == off.columns()[0]
    # a disabled section does not change the run, nor its content hash
    assert scenario_hash(base.with_changes(sensors={"enabled": False}).data) == \
        scenario_hash(base.data)
    assert scenario_hash(base.with_changes(sensors={}).data) != scenario_hash(base.data)
    real, rec_real = run_scenario(base.with_changes(sensors={}, drive={}), progress=False)
    assert not rec_real["diverged"]
    assert rec_real["rms_error_settled_rad"] > 2 * rec["rms_error_settled_rad"]
    # the controller read the sensors' outputs: the quantised plant positions, one sample late
    q, qm = real["plant.q"], real["sensors.q_meas"]
    r = 2 * np.pi / (2 ** 20 * 100)
    assert np.max(np.abs(qm[1:] - q[:-1])) <= r / 2 * (1 + 1e-6)
    counts = qm / r
    assert np.max(np.abs(counts - np.rint(counts))) < 1e-6


def test_sensor_and_drive_sections_are_strict():
    base = load("joint_ctc_x1")
    cases = [
        ({"sensors": {"noise_sd": 1e-5}}, r"unknown field \[sensors\]\.noise_sd \(did you mean "
                                          r"'noise_std'\?\)"),
        ({"drive": {"bandwith_hz": 100.0}}, r"did you mean 'bandwidth_hz'"),
        ({"sensors": {"cutoff_hz": 100.0}}, r"\[sensors\]\.cutoff_hz is not used: "
                                            r"\[sensors\]\.velocity is not 'filtered'"),
        ({"sensors": {"velocity": "filtered"}}, r"needs \[sensors\]\.cutoff_hz"),
        ({"drive": {"damping": 0.5}}, r"\[drive\]\.damping is not used: \[drive\]\.order is 1"),
        ({"sensors": {"enabled": 1}}, r"\[sensors\]\.enabled must be true or false"),
        ({"sensors": {"velocity": "observer"}}, r"\[sensors\]\.velocity = 'observer'; allowed"),
        ({"sensors": {"resolution": 1e-6, "gear_ratio": 50.0}}, r"not both"),
        ({"sensors": {"noise_std": -1.0}}, r"\[sensors\]\.noise_std must be >= 0"),
        ({"sensors": {"delay_steps": -1}}, r"\[sensors\]\.delay_steps must be >= 0"),
        ({"drive": {"order": 3}}, r"\[drive\]\.order must be 1 or 2"),
        ({"drive": {"bandwidth_hz": 0.0}}, r"\[drive\]\.bandwidth_hz must be > 0"),
    ]
    for changes, pattern in cases:
        with pytest.raises(schema.ScenarioError, match=pattern):
            base.with_changes(**changes)
    sc = base.with_changes(sensors={"noise_std": [1e-5, 1e-5]})
    with pytest.raises(schema.ScenarioError, match=r"\[sensors\]: sensors: noise_std"):
        build_diagram(sc)
    # the checked data round-trips with each section on or off (metadata.json's scenario)
    on = base.with_changes(sensors={}, drive={"order": 2, "damping": 0.9})
    assert schema.recheck(on.data).data == on.data
    assert schema.recheck(base.data).data == base.data
    assert not schema.recheck(base.data)["sensors"]["enabled"]
