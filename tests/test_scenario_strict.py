"""Scenario strictness: a field the chosen part does not use is refused; the adaptive blocks
follow the master step (issue 9, item 7)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.master import Master
from cosim.scenario import (
    SCHEMA,
    USED_BY,
    Scenario,
    ScenarioError,
    build_diagram,
    check,
    load,
    shipped,
)


@pytest.mark.parametrize(
    ("raw", "field", "part"),
    [
        ({"trajectory": {"type": "ellipse", "amplitude": 0.5}}, "[trajectory].amplitude",
         "trajectory type 'ellipse'"),
        ({"trajectory": {"type": "sines", "centre": [1.0, 0.0, 1.0]}}, "[trajectory].centre",
         "trajectory type 'sines'"),
        ({"trajectory": {"type": "sines", "times": [0.0, 1.0]}}, "[trajectory].times",
         "trajectory type 'sines'"),
        ({"trajectory": {"type": "quintic", "preset": "none", "times": [0.0, 1.0],
                         "waypoints": [[0.0] * 6, [0.1] * 6]}}, "[trajectory].preset",
         "trajectory type 'quintic'"),
        ({"controller": {"type": "ctc", "gamma": 5.0}}, "[controller].gamma",
         "controller type 'ctc'"),
        ({"controller": {"type": "ctc", "kd": 20.0}}, "[controller].kd",
         "controller type 'ctc'"),
        ({"controller": {"type": "ctc", "lambda": 10.0}}, "[controller].lambda",
         "controller type 'ctc'"),
        ({"controller": {"gamma_mode": "scaled"}}, "[controller].gamma_mode",
         "controller type 'ctc'"),
        ({"controller": {"type": "pd", "sigma": 0.1}}, "[controller].sigma",
         "controller type 'pd'"),
        ({"controller": {"type": "ctc", "sample_time": 0.001}}, "[controller].sample_time",
         "controller type 'ctc'"),
        ({"controller": {"type": "actc", "lambda": 10.0}}, "[controller].lambda",
         "controller type 'actc'"),
        ({"controller": {"type": "slotine", "kp": 100.0}}, "[controller].kp",
         "controller type 'slotine'"),
        ({"controller": {"type": "slotine", "kv": 20.0}}, "[controller].kv",
         "controller type 'slotine'"),
        ({"robot": {"model": "irb6620", "urdf": "arm.urdf"}}, "[robot].urdf",
         "robot model 'irb6620'"),
    ],
)
def test_a_field_the_chosen_part_ignores_is_refused(raw, field, part):
    with pytest.raises(ScenarioError) as err:
        check(raw)
    msg = str(err.value)
    assert f"{field} is not used by {part}" in msg, msg


def test_a_field_that_another_value_makes_unused_is_refused():
    with pytest.raises(ScenarioError, match=r"\[plant\]\.payload_com is not used: "
                                            r"\[plant\]\.payload_mass is 0"):
        check({"plant": {"payload_com": [0.0, 0.0, 0.1]}})
    check({"plant": {"payload_mass": 5.0, "payload_com": [0.0, 0.0, 0.1]}})


def test_the_table_covers_every_field_and_only_known_ones():
    for sec, (selector, rows) in USED_BY.items():
        fields = set(SCHEMA[sec]) - {selector}
        listed = set().union(*rows.values())
        assert listed <= fields, (sec, listed - fields)
        assert fields <= listed, f"[{sec}] fields in no row of USED_BY: {fields - listed}"
        allowed = SCHEMA[sec][selector][2]
        assert set(rows) == set(allowed), (sec, set(rows) ^ set(allowed))


def test_defaults_do_not_count_and_shipped_files_load():
    # every field of every controller type has a default: none of them is "given"
    for kind in ("ctc", "actc", "pd", "slotine"):
        check({"controller": {"type": kind}})
    assert len(shipped()) >= 21  # the 21 of the first release and those added since
    for path in shipped():
        load(path)
    # changing the type drops nothing silently: the adaptive fields must be removed
    actc = load("joint_actc_x1.5")
    with pytest.raises(ScenarioError, match=r"\[controller\]\.gamma is not used by controller "
                                            r"type 'ctc'"):
        actc.with_changes(controller={"type": "ctc"})
    ctc = actc.with_changes(controller={"type": "ctc", "gamma": None, "gamma_mode": None,
                                        "m_min_factor": None, "m_max_factor": None})
    assert ctc["controller"]["type"] == "ctc" and ctc["controller"]["gamma"] == 500.0
    # a Scenario made from checked data alone: only non-default fields count as given
    bare = Scenario(actc.data)
    assert bare.with_changes(master={"duration": 1.0})["controller"]["gamma"] == 500.0


def test_slotine_reads_kd_not_kv():
    sc = load("joint_slotine_x1.5").with_changes(controller={"kd": 35.0})
    d, _ = build_diagram(sc)
    try:
        np.testing.assert_array_equal(d.blocks["slotine"].K_D, np.full(6, 35.0))
    finally:
        d.blocks["plant"].close()


def _m_hat_steps(sc) -> tuple[float, np.ndarray]:
    d, ctx = build_diagram(sc)
    blk = d.blocks["actc"]
    res = Master(d, sc["master"]["step"], log=ctx["log"], progress=False).run(
        sc["master"]["duration"])
    changed = np.any(np.diff(res["actc.m_hat"], axis=0) != 0.0, axis=1)
    return blk.sample_time, changed


def test_adaptive_block_follows_the_master_step():
    sc = load("joint_actc_x1.5").with_changes(master={"step": 0.002, "duration": 0.05})
    ts, changed = _m_hat_steps(sc)
    assert ts == 0.002
    # the plant starts on the trajectory (zero error): the first update changes nothing;
    # from then on the estimates move at every 2 ms master step
    assert changed[1:].all()
    # an explicit sample time of two master steps: the estimates move every other step
    sc = load("joint_actc_x1.5").with_changes(master={"step": 0.001, "duration": 0.05},
                                              controller={"sample_time": 0.002})
    ts, changed = _m_hat_steps(sc)
    assert ts == 0.002
    assert changed[3::2].all() and not changed[0::2].any()


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"controller": {"type": "actc", "sample_time": 0.0015}},
         r"\[controller\]\.sample_time = 0\.0015 s must be a whole multiple .* of "
         r"\[master\]\.step = 0\.001 s"),
        ({"controller": {"type": "actc", "sample_time": 0.001}, "master": {"step": 0.002}},
         r"\[controller\]\.sample_time = 0\.001 s must be a whole multiple"),
        ({"controller": {"type": "slotine", "sample_time": -0.001}},
         r"\[controller\]\.sample_time = -0\.001 s must be"),
        ({"master": {"step": 0.003, "duration": 1.0}},
         r"\[master\]\.duration = 1\.0 s is not a whole number of \[master\]\.step"),
    ],
)
def test_steps_the_blocks_cannot_follow_name_the_field(raw, message):
    with pytest.raises(ScenarioError, match=message):
        check(raw)
