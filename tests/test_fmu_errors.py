"""Bad input gets fmi2Error (or fmi2Discard) and a log message naming the variable; the
instance frees cleanly afterwards. Joint-range excursions warn once each."""

from __future__ import annotations

import math
from collections.abc import Callable
from ctypes import c_int, c_void_p
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

import fmu
from fmu.runner import Session
from plant import Robot

ERROR, DISCARD = 3, 2


def expect(s: Session, call: Callable[[], object], status: int, *words: str) -> None:
    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == status
    text = " | ".join(m for st, _c, m in s.messages if st in ("error", "discard"))
    for w in words:
        assert w in text, (w, text)


@pytest.fixture()
def cs():
    s = Session(fmu.default_fmu())
    yield s
    s.close()  # after every error: frees cleanly


def init(s: Session) -> None:
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()


def test_nan_input(cs: Session) -> None:
    cs.initialize()
    expect(cs, lambda: cs.set(["tau[3]"], [math.nan]), ERROR, "tau[3]", "not a finite")


def test_inf_wrench(cs: Session) -> None:
    cs.initialize()
    # f_tip[5] is an alias of force_tip[2]: the message names the one-unit variable.
    expect(cs, lambda: cs.set(["f_tip[5]"], [math.inf]), ERROR, "force_tip[2]")


def test_inf_parameter(cs: Session) -> None:
    init(cs)
    expect(cs, lambda: cs.set(["gravity[2]"], [-math.inf]), ERROR, "gravity[2]")


def test_negative_mass(cs: Session) -> None:
    init(cs)
    expect(cs, lambda: cs.set(["link[2].mass"], [-1.0]), ERROR, "link[2].mass", ">= 0")


def test_negative_friction(cs: Session) -> None:
    init(cs)
    expect(cs, lambda: cs.set(["joint[4].coulomb"], [-0.1]), ERROR, "joint[4].coulomb")


def test_inertia_not_positive_definite(cs: Session) -> None:
    init(cs)
    cs.set(["link[3].Iyy"], [-2.0])
    expect(cs, cs.fmu.exitInitializationMode, ERROR, "link[3]", "not positive semi-definite")


def test_inertia_triangle_inequality_between_steps(cs: Session) -> None:
    cs.initialize()
    cs.fmu.doStep(0.0, 1e-3)
    cs.set(["link[5].Ixx", "link[5].Iyy", "link[5].Izz"], [1.0, 1.0, 5.0])  # tunable
    expect(cs, lambda: cs.fmu.doStep(1e-3, 1e-3), ERROR, "link[5]", "triangle")


def test_massless_payload_with_inertia(cs: Session) -> None:
    init(cs)
    cs.set(["payload.Ixx"], [0.1])
    expect(cs, cs.fmu.exitInitializationMode, ERROR, "payload", "massless")


@pytest.mark.parametrize("h", [0.0, -1e-3])
def test_internal_step_not_positive(cs: Session, h: float) -> None:
    init(cs)
    expect(cs, lambda: cs.set(["h_internal"], [h]), ERROR, "h_internal", "> 0")


@pytest.mark.parametrize("H", [0.0, -1e-3, math.nan])
def test_communication_step_not_positive(cs: Session, H: float) -> None:
    cs.initialize()
    expect(cs, lambda: cs.fmu.doStep(0.0, H), ERROR, "communicationStepSize")


def test_wrong_communication_point(cs: Session) -> None:
    cs.initialize()
    expect(cs, lambda: cs.fmu.doStep(0.5, 1e-3), ERROR, "currentCommunicationPoint")


def test_divergence_is_a_discard(cs: Session) -> None:
    cs.initialize()
    cs.set(["tau[6]"], [1e305])
    q_before = cs.get(["q[6]"])
    expect(cs, lambda: cs.fmu.doStep(0.0, 1.0), DISCARD, "diverged")
    assert np.array_equal(cs.get(["q[6]"]), q_before)  # state kept at the step start


def test_call_sequence(cs: Session) -> None:
    expect(cs, lambda: cs.fmu.doStep(0.0, 1e-3), ERROR, "fmi2DoStep", "state instantiated")
    cs.fmu.reset()  # allowed from the error state; the instance is usable again
    expect(cs, lambda: cs.get(["q[1]"]), ERROR, "fmi2GetReal", "instantiated")
    cs.fmu.reset()
    cs.initialize()
    expect(cs, cs.fmu.enterInitializationMode, ERROR, "fmi2EnterInitializationMode")
    cs.fmu.reset()
    cs.initialize()
    cs.fmu.doStep(0.0, 1e-3)
    assert np.isfinite(cs.get(["q[1]"])[0])


def test_model_exchange_call_on_cs_instance(cs: Session) -> None:
    cs.initialize()
    fn = cs.fmu.dll.fmi2EnterContinuousTimeMode
    fn.argtypes, fn.restype = [c_void_p], c_int
    assert fn(cs.fmu.component) == ERROR
    assert any("not available in co-simulation" in m for m in cs.errors())


def test_set_output_and_fixed_parameter(cs: Session) -> None:
    cs.initialize()
    expect(cs, lambda: cs.set(["q[1]"], [0.0]), ERROR, "q[1] is an output")
    cs.fmu.reset()
    cs.initialize()
    expect(cs, lambda: cs.set(["q0[2]"], [0.1]), ERROR, "q0[2]", "fixed")


def test_unknown_value_reference(cs: Session) -> None:
    cs.initialize()
    expect(cs, lambda: cs.fmu.setReal([6], [1.0]), ERROR, "unknown value reference 6")


def test_directional_derivative_wrt_parameter(cs: Session) -> None:
    cs.initialize()
    expect(cs, lambda: cs.fmu.getDirectionalDerivative([cs.vr["qdd[1]"]],
                                                       [cs.vr["link[1].mass"]], [1.0]),
           ERROR, "link[1].mass", "not a known")


def test_wrong_guid() -> None:
    s = Session(fmu.default_fmu(), guid="{00000000-0000-0000-0000-000000000000}",
                instantiate=False)
    with pytest.raises(Exception, match="Failed to instantiate"):
        s.fmu.instantiate(callbacks=s.callbacks)
    assert any("wrong GUID" in m for m in s.errors())
    s.close()


@pytest.mark.parametrize("policy", [1, 2])
def test_range_warning_once_per_excursion(tmp_path: Path, policy: int) -> None:
    """A pendulum with limits [-0.5, 0.5] rad released at 0.8 rad leaves its range on both
    sides every swing; each excursion is reported exactly once: range_policy 1 (log) as an
    OK message of category logLimits, 2 (warning) as fmi2Warning."""
    robot = Robot(name="limited", link_names=["bob"], joint_names=["hinge"],
                  joint_types=["revolute"], joint_origin=[[0, 0, 0]],
                  joint_rotation=[np.eye(3)], axis=[[0, 1, 0]], mass=[2.0],
                  com=[[0, 0, -0.5]], inertia=[np.eye(3) * 0.01],
                  position_limits=[[-0.5, 0.5]])
    path = fmu.build(robot, tmp_path / "limited.fmu", q0=[0.8])
    with Session(path) as s:
        s.set_integer(["range_policy"], [policy])
        s.initialize()
        q = [s.get(["q[1]"])[0]]
        for k in range(3000):  # about two periods
            s.fmu.doStep(k * 1e-3, 1e-3)
            q.append(s.get(["q[1]"])[0])
        want = ("ok", "logLimits") if policy == 1 else ("warning", "logStatusWarning")
        warnings = [m for st, c, m in s.messages
                    if "left the joint range" in m and (st, c) == want]
        if policy == 1:
            assert not s.warnings()
    outside = np.abs(np.array(q)) > 0.5
    excursions = int(outside[0]) + int(np.sum(outside[1:] & ~outside[:-1]))
    assert excursions >= 4
    assert len(warnings) == excursions
    assert all("q[1]" in w for w in warnings)
