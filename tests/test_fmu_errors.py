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


# ---------------------------------------------------------------- errors that explain
# themselves: bad start values, robot.txt values and restored states are refused with the
# FMU's own one-line reason, through FMUBlock as through fmpy.

def edited_fmu(src: Path, dst: Path, member: str, edit: Callable[[str], str]) -> Path:
    """A copy of the FMU `src` with the text of one member changed by `edit`."""
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == member:
                data = edit(data.decode()).encode()
            zout.writestr(item, data)
    return dst


def with_start(name: str, value: str) -> Callable[[str], str]:
    """Edit of modelDescription.xml: variable `name`'s start becomes `value` (FMI 2.0: on
    the type element inside the ScalarVariable; FMI 3.0: on the variable)."""
    import re

    def edit(text: str) -> str:
        head = r'(name="' + re.escape(name) + r'"[^>]*?'
        for pattern in (head + r'\sstart=")[^"]*', head + r'>\s*<\w+\s[^>]*?start=")[^"]*'):
            out, n = re.subn(pattern, lambda m: m.group(1) + value, text, count=1)
            if n:
                return out
        raise AssertionError(name)
    return edit


BAD_STARTS = [  # (fmi, variable, start, words the one line must hold)
    (2, "h_internal", "-1", ("h_internal = -1", "> 0")),
    (3, "h_internal", "-1", ("h_internal = -1", "> 0")),
    (2, "link[2].mass", "NaN", ("link[2].mass = nan", "not a finite")),
    (2, "range_policy", "7", ("range_policy = 7", "0 (ignore)")),
    (3, "range_policy", "7", ("range_policy = 7", "0 (ignore)")),
    (3, "q0", "0 0 0", ("q0", "3 start values", "expected 6")),
    (3, "q0", "0 0 0 0 0 0 0 0", ("q0", "8 start values", "expected 6")),
]


def bad_start_fmu(tmp_path: Path, fmi: int, name: str, value: str) -> Path:
    return edited_fmu(fmu.default_fmu(fmi=fmi), tmp_path / f"bad{fmi}.fmu",
                      "modelDescription.xml", with_start(name, value))


def one_line(text: str, *words: str) -> None:
    assert "\n" not in text.strip() and "Traceback" not in text, text
    assert "failed with status" not in text, text
    for w in words:
        assert w in text, (w, text)


@pytest.mark.parametrize(("fmi", "name", "value", "words"), BAD_STARTS)
def test_bad_start_is_the_fmus_reason_through_fmublock(tmp_path: Path, fmi: int, name: str,
                                                       value: str, words: tuple) -> None:
    from cosim.core.fmu_block import FMUBlock, FMUError

    path = bad_start_fmu(tmp_path, fmi, name, value)
    block = FMUBlock(path)
    block.bind_step(1e-3)
    with pytest.raises(FMUError) as info:
        block.reset(0.0)
    block.close()  # no second failing call (fmi2Terminate) after the refused instance
    text = str(info.value)
    assert info.value.setup
    assert text.startswith(f"plant: fmi{fmi}Instantiate"), text
    one_line(text, f"bad{fmi}.fmu: modelDescription.xml", *words)


def test_fmi3_parameter_of_a_wrong_length_start_names_the_variable(tmp_path: Path) -> None:
    from cosim.core.fmu_block import FMUBlock

    path = bad_start_fmu(tmp_path, 3, "q0", "0 0 0")
    with pytest.raises(ValueError) as info:  # not a numpy broadcast message
        FMUBlock(path, parameters={"q0[2]": 0.1})
    one_line(str(info.value), "bad3.fmu", "'q0'", "3 start values")


def _free_fall(path: Path, parameters: dict, seconds: float) -> str:
    """FMUBlock at zero torque from the start values for `seconds`: "" or the error."""
    from cosim.core.fmu_block import FMUBlock, FMUError

    block = FMUBlock(path, parameters=parameters)
    block.bind_step(1e-3)
    zeros = {p.name: np.zeros(p.width) for p in block.input_ports}
    try:
        block.reset(0.0)
        for k in range(int(round(seconds / 1e-3))):
            block.outputs(k * 1e-3, zeros)
            block.update(k * 1e-3, zeros)
    except FMUError as exc:
        return str(exc)
    finally:
        block.close()
    return ""


@pytest.mark.parametrize("fmi", [2, 3])
def test_integer_parameters_through_fmublock(fmi: int) -> None:
    """range_policy and max_substeps (FMI 2.0 Integer, set with fmi2SetInteger) change the
    run as they do in FMI 3.0: the free fall leaves a speed limit at t = 0.121 s, an error
    under range_policy 3, nothing under 0; one substep of 0.1 ms cannot cover 1 ms."""
    path = fmu.default_fmu(fmi=fmi)
    assert _free_fall(path, {"range_policy": 0}, 0.2) == ""
    err = _free_fall(path, {"range_policy": 3}, 0.2)
    one_line(err, f"plant: fmi{fmi}DoStep", "qd_max[3]", "range_policy = 3")
    err = _free_fall(path, {"max_substeps": 1, "h_internal": 1e-4}, 0.01)
    one_line(err, f"plant: fmi{fmi}DoStep", "max_substeps")
    from cosim.core.fmu_block import FMUBlock

    with pytest.raises(ValueError, match="'range_policy' is an integer"):
        FMUBlock(path, parameters={"range_policy": 1.5})


def _robot_txt_with(field: str, index: int, value: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        lines = text.splitlines()
        for i, line in enumerate(lines):
            words = line.split()
            if words and words[0] == field:
                words[1 + index] = value
                lines[i] = " ".join(words)
                return "\n".join(lines) + "\n"
        raise AssertionError(field)
    return edit


@pytest.mark.parametrize("fmi", [2, 3])
def test_robot_txt_values_pass_the_set_real_checks(tmp_path: Path, fmi: int) -> None:
    """A negative link mass in resources/robot.txt is refused at instantiate, naming the
    field, as fmi2SetReal refuses it (needs the FMU binary of this change)."""
    from cosim.core.fmu_block import FMUBlock, FMUError

    path = edited_fmu(fmu.default_fmu(fmi=fmi), tmp_path / "neg.fmu", "resources/robot.txt",
                      _robot_txt_with("mass", 1, "-50"))
    block = FMUBlock(path)
    with pytest.raises(FMUError) as info:
        block.reset(0.0)
    block.close()
    one_line(str(info.value), "neg.fmu: resources/robot.txt", "link[2].mass = -50", ">= 0")


def _fnv1a(data: bytes) -> int:
    h = 1469598103934665603
    for b in data:
        h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


def forged(blob: bytes, field: str, index: int, value: float) -> bytes:
    """A serialized state (fmu/cpp/model.hpp State: a 40-byte header with the time, then
    every group's `capacity` doubles in table order, ..., the FNV-1a checksum last) with
    one element changed and the checksum recomputed, as a forger would."""
    import struct

    offset = 40
    for g in fmu.GROUPS:
        if g.field == field:
            break
        offset += 8 * g.capacity
    else:
        raise AssertionError(field)
    out = bytearray(blob)
    out[offset + 8 * index:offset + 8 * index + 8] = struct.pack("<d", value)
    out[-8:] = struct.pack("<Q", _fnv1a(bytes(out[:-8])))
    return bytes(out)


FORGERIES = [("h_internal", 0, -1.0, "h_internal = -1"),
             ("mass", 1, -50.0, "link[2].mass = -50"),
             ("range_policy", 0, 7.0, "range_policy = 7")]


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize(("field", "index", "value", "words"), FORGERIES)
def test_forged_state_is_refused(fmi: int, field: str, index: int, value: float,
                                 words: str) -> None:
    """A state with a recomputed checksum carrying a value fmi2SetReal refuses is refused
    by deserialize and set-state alike, naming the variable (needs the FMU binary of this
    change)."""
    from cosim.core.fmu_block import FMUBlock, FMUError

    block = FMUBlock(fmu.default_fmu(fmi=fmi))
    block.bind_step(1e-3)
    block.reset(0.0)
    slave, call = block.fmi.slave, block.fmi.call
    try:
        ser = slave.serializeFMUState if fmi == 3 else slave.serializeFMUstate
        de = slave.deserializeFMUState if fmi == 3 else slave.deSerializeFMUstate
        name = "fmi3DeserializeFMUState" if fmi == 3 else "fmi2DeSerializeFMUstate"
        state = block.get_state()
        blob = bytes(ser(state))
        assert call(name, de, blob) is not None  # the genuine state is accepted
        with pytest.raises(FMUError) as info:
            call(name, de, forged(blob, field, index, value))
        one_line(str(info.value), name, words)
    finally:
        block._failed = True  # the instance is in its error state: free it, no terminate
        block.close()
