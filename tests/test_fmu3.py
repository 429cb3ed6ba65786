"""The FMI 3.0 FMU (fmu/cpp/fmi3.cpp, fmu/description3.py) through fmpy's FMU3Slave and
FMU3Model, against the FMI 2.0 FMU of the same robot (bit for bit: one model, one core),
finite differences and its own adjoint."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Model, FMU3Slave, fmi3LogMessageCallback
from fmpy.validation import validate_fmu

import controllers as ctl
import fmu
from cosim import Diagram, Master
from cosim.fmu_block import FMUBlock
from cosim.scenario import fmu_parameters
from fmu.description import unit_of
from fmu.description3 import DOF_VR, unit_type, variables3
from fmu.runner import Session
from plant import Robot

sys.path.insert(0, str(Path(__file__).parent / "data"))
from plant_chains import random_chain  # noqa: E402
from test_cosim_fmu import Hold  # noqa: E402

H = 1e-3
STATUS = ("ok", "warning", "discard", "error", "fatal")


class Session3:
    """One FMI 3.0 instance (kind "CoSimulation" or "ModelExchange") with its log
    captured and its variables by name (value reference, element count)."""

    def __init__(self, path: str | Path, kind: str = "CoSimulation", *,
                 unzipdir: str | None = None, token: str | None = None) -> None:
        self.path = str(path)
        self.own_dir = unzipdir is None
        self.unzipdir = unzipdir or extract(self.path, tempfile.mkdtemp(prefix="soafmu3_"))
        self.md = read_model_description(self.unzipdir)
        self.var = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[str, str, str]] = []
        cls = FMU3Slave if kind == "CoSimulation" else FMU3Model
        self.fmu = cls(guid=token or self.md.guid, unzipDirectory=self.unzipdir,
                       modelIdentifier=self.md.coSimulation.modelIdentifier,
                       instanceName="robot")

        def log(env, status, category, message):
            self.messages.append((STATUS[status], category.decode(), message.decode()))

        self._log = fmi3LogMessageCallback(log)
        self.fmu.instantiate(logMessage=self._log)
        self.n = self.size("q")

    def size(self, name: str) -> int:
        v = self.var[name]
        return int(np.prod(v.shape)) if v.shape else 1

    def vr(self, name: str) -> int:
        return self.var[name].valueReference

    def get(self, *names: str) -> np.ndarray:
        return np.array(self.fmu.getFloat64([self.vr(n) for n in names],
                                            sum(self.size(n) for n in names)))

    def set(self, name: str, values) -> None:
        self.fmu.setFloat64([self.vr(name)], [float(v) for v in np.ravel(values)])

    def initialize(self, start: dict | None = None) -> None:
        self.fmu.enterInitializationMode(startTime=0.0)
        for name, value in (start or {}).items():
            self.set(name, value)
        self.fmu.exitInitializationMode()

    def raw(self, name: str):
        return self.fmu._functions[name]

    def step(self, t: float, h: float = H) -> int:
        flags = [ctypes.c_bool() for _ in range(3)]
        last = ctypes.c_double()
        return self.raw("fmi3DoStep")(self.fmu.component, t, h, True,
                                      *(ctypes.byref(f) for f in flags), ctypes.byref(last))

    def errors(self) -> list[str]:
        return [m for s, _c, m in self.messages if s in ("error", "fatal")]

    def close(self) -> None:
        if self.fmu.component is not None:
            self.fmu.freeInstance()
            self.fmu.component = None
        if self.own_dir:
            shutil.rmtree(self.unzipdir, ignore_errors=True)

    def __enter__(self) -> Session3:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


OUTPUTS = ("q", "qd", "qdd", "p_tip", "quat_tip", "omega_tip", "velocity_tip")


def fmi2_names(robot: Robot, name: str) -> list[str]:
    """The FMI 2.0 scalar names of the elements of FMI 3.0 variable `name`."""
    v = next(v for v in variables3(robot.joint_types) if v.name == name)
    return [e.name for e in v.elements]


@pytest.fixture(scope="module")
def irb() -> Robot:
    return Robot.irb6620()


# ---------------------------------------------------------------------- description
def test_fmi3_fmus_pass_validation_and_hold_the_table(tmp_path, irb):
    mixed = random_chain(4, seed=3, prismatic=(1,))
    built = fmu.build(mixed, tmp_path / "mixed3.fmu", fmi=3)
    for path in (fmu.default_fmu(fmi=3), built):
        assert validate_fmu(str(path)) == [], path
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            assert "binaries/x86_64-linux/soacosim_robot.so" in names
            assert all((i.external_attr >> 16) & 0o777 == 0o644 for i in z.infolist())
    assert read_model_description(str(fmu.default_fmu(fmi=3))).guid == \
        read_model_description(str(fmu.default_fmu())).guid  # one resource file
    # The description this source tree writes (the installed FMU's may be older).
    md = read_model_description(str(fmu.build(irb, tmp_path / "irb3.fmu", fmi=3,
                                              platforms=["linux64"], sources=False)))
    assert md.fmiVersion == "3.0" and md.coSimulation and md.modelExchange
    v = {x.name: x for x in md.modelVariables}
    # Native arrays, one unit each; the FMI 2.0 scalars as elements.
    for name, shape, unit in (("tau", (6,), "N.m"), ("q", (6,), "rad"), ("qdd", (6,), "rad/s2"),
                              ("moment_tip", (3,), "N.m"), ("force_tip", (3,), "N"),
                              ("omega_tip", (3,), "rad/s"), ("velocity_tip", (3,), "m/s"),
                              ("q0", (6,), "rad"), ("link[2].com", (3,), "m"),
                              ("gravity", (3,), "m/s2"), ("quat_tip", (4,), "1")):
        assert v[name].type == "Float64" and v[name].shape == shape, name
        # Units on declared types (<TypeDefinitions>, as the Reference FMUs declare them),
        # none on the variable itself.
        assert v[name].unit is None and unit_of(v[name]) == unit, name
        assert v[name].declaredType.name == unit_type(unit), name
    assert v["q"].declaredType.displayUnit == "deg" and v["q"].declaredType.quantity == "Angle"
    assert v["time"].unit is None and unit_of(v["time"]) == "s"
    types = [t.name for t in md.typeDefinitions]
    assert len(types) == len(set(types))
    # Limits: bounds a tool's parameter dialog enforces; moments of inertia >= 0.
    assert v["tau_max"].min == "0" and v["qd_max"].min == "0" and v["link[1].mass"].min == "0"
    assert v["link[3].Ixx"].min == v["link[3].Izz"].min == v["payload.Iyy"].min == "0.0"
    assert v["link[3].Ixy"].min is None
    assert v["link[2].mass"].shape == () and v["h_internal"].shape == ()
    assert "f_tip" not in v and "tau[1]" not in v
    # range_policy: an Enumeration with the FMI 2.0 Integer's values, default log.
    rp = v["range_policy"]
    assert rp.type == "Enumeration" and int(rp.start) == 1
    assert [(i.name, int(i.value)) for i in rp.declaredType.items] == [
        ("ignore", 0), ("log", 1), ("warning", 2), ("error", 3)]
    assert v["dof"].valueReference == DOF_VR and int(v["dof"].start) == 6
    # Direct feedthrough only into qdd.
    inputs = {v["tau"], v["moment_tip"], v["force_tip"]}
    for out in md.outputs:
        assert (inputs & set(out.dependencies)) == (inputs if out.variable.name == "qdd"
                                                    else set()), out.variable.name
    assert [d.variable.name for d in md.derivatives] == ["qd", "qdd"]
    # A mixed revolute/prismatic array carries no single unit.
    mv = {x.name: x for x in read_model_description(str(built)).modelVariables}
    assert unit_of(mv["q"]) is None and mv["q"].declaredType is None
    assert "rad, m, rad, rad" in mv["q"].description
    # The binary decodes every variable of the description with its declared size.
    with Session3(built) as s:
        s.initialize()
        names = [x.name for x in s.md.modelVariables if x.type == "Float64"]
        values = s.get(*names)
        assert values.size == sum(s.size(x) for x in names) > 100
        assert np.array_equal(s.get("q0"), s.get("q")) and s.size("q") == 4


def test_every_fmi3_variable_reaches_its_own_slot(irb):
    """Set every settable array to distinct values and read all back; an element inside
    an array, a wrong element count and a wrong type are refused."""
    with Session3(fmu.default_fmu(fmi=3)) as s:
        s.fmu.enterInitializationMode()
        floats = [x for x in s.md.modelVariables if x.type == "Float64"
                  and x.causality in ("input", "parameter")]
        expect = {}
        for i, x in enumerate(floats):
            vals = np.asarray([float(y) for y in str(x.start).split()]) * (1 + 1e-3 * i) + (
                1e-6 * np.arange(s.size(x.name)))
            if x.name.startswith(("link", "payload")) and "mass" not in x.name \
                    and "com" not in x.name:
                vals = np.asarray([float(y) for y in str(x.start).split()])  # stay physical
            s.set(x.name, vals)
            expect[x.name] = vals
        s.fmu.exitInitializationMode()
        for name, vals in expect.items():
            assert np.array_equal(s.get(name), vals), name
        assert s.fmu.getInt32([DOF_VR], 1) == [6]
        c = s.fmu.component
        get = s.raw("fmi3GetFloat64")
        buf = (ctypes.c_double * 6)()
        one = (ctypes.c_uint * 1)(s.vr("q") + 1)  # q[2]: inside the array q
        assert get(c, one, 1, buf, 1) == 3
        assert "inside an array" in s.errors()[-1]
    with Session3(fmu.default_fmu(fmi=3)) as s:
        s.initialize()
        vr = (ctypes.c_uint * 1)(s.vr("q"))
        assert s.raw("fmi3GetFloat64")(s.fmu.component, vr, 1, (ctypes.c_double * 6)(), 5) == 3
        assert "nValues = 5" in s.errors()[-1] and "6 elements" in s.errors()[-1]
    with Session3(fmu.default_fmu(fmi=3)) as s:
        s.initialize()
        vr = (ctypes.c_uint * 1)(s.vr("range_policy"))
        assert s.raw("fmi3GetFloat64")(s.fmu.component, vr, 1, (ctypes.c_double * 1)(), 1) == 3
        assert "Enumeration" in s.errors()[-1]


# ---------------------------------------------------------------------- FMI 2.0 = FMI 3.0
def test_cosimulation_equals_fmi2_bit_for_bit(irb):
    """Same inputs (torques and a flange wrench), same parameters: every output of every
    step is the same double."""
    rng = np.random.default_rng(7)
    amp = rng.uniform(50, 400, 6)
    wrench = np.array([3.0, -2.0, 1.0, 40.0, -25.0, 60.0])
    q0 = np.array([0.1, 0.3, -0.2, 0.4, 0.5, -0.6])
    with Session(fmu.default_fmu()) as s2, Session3(fmu.default_fmu(fmi=3)) as s3:
        s2.initialize({**{f"q0[{k + 1}]": q0[k] for k in range(6)},
                       "link[3].mass": 150.0, "h_internal": 4e-4})
        s3.initialize({"q0": q0, "link[3].mass": 150.0, "h_internal": 4e-4})
        names2 = [n for o in OUTPUTS for n in fmi2_names(irb, o)]
        t = 0.0
        for k in range(400):
            tau = amp * np.sin(2 * np.pi * 1.5 * t + np.arange(6))
            s2.set([f"tau[{j + 1}]" for j in range(6)], tau)
            s2.set(fmi2_names(irb, "moment_tip") + fmi2_names(irb, "force_tip"), wrench)
            s3.set("tau", tau)
            s3.set("moment_tip", wrench[:3])
            s3.set("force_tip", wrench[3:])
            s2.fmu.doStep(t, H)
            assert s3.step(t) <= 1
            t += H
            y2, y3 = s2.get(names2), s3.get(*OUTPUTS)
            assert np.array_equal(y2, y3), k
        assert np.abs(y3[:6] - q0).max() > 0.05  # it moved


def test_model_exchange_equals_fmi2_bit_for_bit(irb):
    """fmpy's CVode over both ME interfaces, same tolerance: the same trajectory."""
    kw = dict(fmi_type="ModelExchange", stop_time=0.5, output_interval=1e-3,
              relative_tolerance=1e-8, start_values={"range_policy": 0})
    r2 = simulate_fmu(str(fmu.default_fmu()), output=[f"q[{k}]" for k in range(1, 7)],
                      validate=False, **kw)
    r3 = simulate_fmu(str(fmu.default_fmu(fmi=3)), output=["q"], **kw)
    q2 = np.column_stack([r2[f"q[{k}]"] for k in range(1, 7)])
    assert q2.shape == r3["q"].shape and np.array_equal(q2, r3["q"])
    assert np.abs(q2[-1]).max() > 0.1
    # The derivative function itself, at a random state with inputs.
    rng = np.random.default_rng(1)
    with Session(fmu.default_fmu(), "ModelExchange") as s2, \
            Session3(fmu.default_fmu(fmi=3), "ModelExchange") as s3:
        s2.initialize()
        s3.initialize()
        s2.fmu.enterContinuousTimeMode()
        s3.fmu.enterContinuousTimeMode()
        for _ in range(5):
            x = rng.uniform(-1, 1, 12)
            tau = rng.uniform(-300, 300, 6)
            s2.set_states(x)
            s2.set([f"tau[{j + 1}]" for j in range(6)], tau)
            buf = (ctypes.c_double * 12)(*x)
            s3.fmu.setContinuousStates(buf, 12)
            s3.set("tau", tau)
            d3 = (ctypes.c_double * 12)()
            s3.fmu.getContinuousStateDerivatives(d3, 12)
            assert np.array_equal(s2.derivatives(), np.array(d3))


# ---------------------------------------------------------------------- FMU state
def test_serialized_state_continues_bit_for_bit_in_a_fresh_instance():
    path = fmu.default_fmu(fmi=3)
    tau = np.array([200.0, -100.0, 50.0, 10.0, -5.0, 2.0])
    with Session3(path) as a:
        a.initialize({"q0": [0.0, 0.2, -0.1, 0.0, 0.3, 0.0]})
        t = 0.0
        for _ in range(150):
            a.set("tau", tau * np.cos(t))
            a.step(t)
            t += H
        blob = a.fmu.serializeFMUState(a.fmu.getFMUState())
        t_saved, ref = t, []
        for _ in range(200):
            a.set("tau", tau * np.cos(t))
            a.step(t)
            t += H
            ref.append(a.get(*OUTPUTS))
    with Session3(path) as b:  # a new instance in another folder
        b.initialize()
        b.fmu.setFMUState(b.fmu.deserializeFMUState(blob))
        t = t_saved
        for k in range(200):
            b.set("tau", tau * np.cos(t))
            assert b.step(t) <= 1
            t += H
            assert np.array_equal(b.get(*OUTPUTS), ref[k]), k
        # A corrupted byte is refused with a message.
        bad = bytearray(blob)
        bad[200] ^= 1
        with pytest.raises(FMICallException):
            b.fmu.deserializeFMUState(bytes(bad))
        assert "corrupted" in b.errors()[-1]


# ---------------------------------------------------------------------- derivatives
def _jacobian(s: Session3, unknowns, knowns) -> np.ndarray:
    """Columns by unit seeds (directional) and rows by unit seeds (adjoint)."""
    uv = [s.vr(n) for n in unknowns]
    kv = [s.vr(n) for n in knowns]
    nu = sum(s.size(n) for n in unknowns)
    nk = sum(s.size(n) for n in knowns)
    cols = np.column_stack([s.fmu.getDirectionalDerivative(uv, kv, np.eye(nk)[j], nu)
                            for j in range(nk)])
    rows = np.vstack([s.fmu.getAdjointDerivative(uv, kv, np.eye(nu)[i], nk)
                      for i in range(nu)])
    return cols, rows


def test_directional_and_adjoint_derivatives_cosimulation(irb):
    with Session3(fmu.default_fmu(fmi=3)) as s, Session(fmu.default_fmu()) as s2:
        start = {"q0": [0.3, 0.2, -0.4, 0.5, 0.6, -0.2], "qd0": [0.5, -0.3, 0.2, 1.0, -0.4, 0.8]}
        s.initialize(start)
        s2.initialize({f"{k}[{j + 1}]": v[j] for k, v in start.items() for j in range(6)})
        for t in (0.0, H):
            s.set("tau", [100, -50, 20, 5, 1, -2])
            s.step(t)
            s2.set([f"tau[{j + 1}]" for j in range(6)], [100, -50, 20, 5, 1, -2])
            s2.fmu.doStep(t, H)
        unknowns, knowns = ["qdd", "p_tip"], ["tau", "moment_tip", "force_tip"]
        cols, rows = _jacobian(s, unknowns, knowns)
        assert np.array_equal(cols, rows)  # J from columns = (J^T from rows)
        assert np.abs(cols[:6]).max() > 1e-4 and np.all(cols[6:] == 0)  # p_tip: no feedthrough
        # Random seeds: v . (J s) = (J^T v) . s
        rng = np.random.default_rng(2)
        uv, kv = [s.vr(n) for n in unknowns], [s.vr(n) for n in knowns]
        for _ in range(3):
            seed, w = rng.normal(size=12), rng.normal(size=9)
            js = np.array(s.fmu.getDirectionalDerivative(uv, kv, seed, 9))
            jtw = np.array(s.fmu.getAdjointDerivative(uv, kv, w, 12))
            assert abs(w @ js - jtw @ seed) <= 1e-12 * np.abs(w) @ np.abs(cols) @ np.abs(seed)
        # The FMI 2.0 directional derivatives at the same state: the same numbers.
        q2 = [s2.vr[n] for n in fmi2_names(irb, "qdd")]
        t2 = [s2.vr[f"tau[{j + 1}]"] for j in range(6)]
        for j in range(6):
            d2 = s2.fmu.getDirectionalDerivative(q2, [t2[j]], [1.0])
            assert np.array_equal(d2, cols[:6, j])
        # Central differences through set/get (qdd is affine in tau).
        base = np.array([100, -50, 20, 5, 1, -2], dtype=float)
        for j in range(6):
            dt = 1.0
            s.set("tau", base + dt * np.eye(6)[j])
            up = s.get("qdd")
            s.set("tau", base - dt * np.eye(6)[j])
            dn = s.get("qdd")
            fd = (up - dn) / (2 * dt)
            assert np.allclose(fd, cols[:6, j], rtol=1e-7, atol=1e-9 * np.abs(cols).max())
        # M^-1 from the plant model: dqdd/dtau, and symmetric.
        q = s.get("q")
        minv = np.linalg.inv(irb.mass_matrix(q))
        assert np.allclose(cols[:6, :6], minv, rtol=1e-10, atol=1e-12 * np.abs(minv).max())


def test_directional_and_adjoint_derivatives_model_exchange():
    with Session3(fmu.default_fmu(fmi=3), "ModelExchange") as s:
        s.initialize()
        s.fmu.enterContinuousTimeMode()
        x = np.array([0.3, 0.2, -0.4, 0.5, 0.6, -0.2, 0.5, -0.3, 0.2, 1.0, -0.4, 0.8])
        s.fmu.setContinuousStates((ctypes.c_double * 12)(*x), 12)
        s.set("tau", [100, -50, 20, 5, 1, -2])
        unknowns, knowns = ["qd", "qdd", "omega_tip"], ["q", "qd", "tau"]
        cols, rows = _jacobian(s, unknowns, knowns)
        assert np.array_equal(cols, rows)
        # d der(q) / d qd = I, d der(q) / d q = 0.
        assert np.array_equal(cols[:6, 6:12], np.eye(6)) and np.all(cols[:6, :6] == 0)
        # Central differences of the derivative function along each state.
        d = (ctypes.c_double * 12)()
        scale = np.abs(cols[6:12]).max()
        for j in range(12):
            e = 1e-5
            xs = []
            for sign in (1, -1):
                s.fmu.setContinuousStates((ctypes.c_double * 12)(*(x + sign * e * np.eye(12)[j])),
                                          12)
                s.fmu.getContinuousStateDerivatives(d, 12)
                xs.append(np.array(d)[6:])
            fd = (xs[0] - xs[1]) / (2 * e)
            assert np.allclose(fd, cols[6:12, j], rtol=1e-5, atol=1e-7 * scale), j


# ---------------------------------------------------------------------- range policy
def test_free_fall_runs_10s_ok_by_default_and_stops_under_error():
    path = fmu.default_fmu(fmi=3)
    with Session3(path) as s:
        s.initialize()
        statuses = {s.step(k * H) for k in range(10000)}
        assert statuses == {0}  # fmi3OK throughout, though joints leave their ranges
        assert any(c == "logLimits" and "left the joint range" in m for _s, c, m in s.messages)
        assert s.get("q").shape == (6,)
    with Session3(path) as s:
        s.fmu.enterInitializationMode()
        s.fmu.setInt64([s.vr("range_policy")], [3])
        s.fmu.exitInitializationMode()
        t, status = 0.0, 0
        while t < 10.0 and status == 0:
            status = s.step(t)
            t += H
        assert status == 3 and t < 10.0  # fmi3Error, before the end
        assert "range_policy = 3" in s.errors()[-1]
        # After fmi3Error only reset / free: a further doStep is refused.
        assert s.step(t) == 3
        assert s.fmu.fmi3Reset(s.fmu.component) == 0


def _edit_start(text: str, md, name: str, start: str) -> str:
    """modelDescription.xml text with variable `name`'s start attribute replaced."""
    v = next(v for v in md.modelVariables if v.name == name)
    i = text.index(f'name="{name}" valueReference="{v.valueReference}"')
    j = text.index(' start="', i)
    k = text.index('"', j + len(' start="'))
    return text[:j] + f' start="{start}"' + text[k + 1:]


def test_edited_xml_start_changes_the_simulation():
    tmp = Path(tempfile.mkdtemp(prefix="soafmu3_edit_"))
    try:
        extract(str(fmu.default_fmu(fmi=3)), str(tmp))
        xml = tmp / "modelDescription.xml"
        original = xml.read_text()
        md = read_model_description(str(tmp))
        xml.write_text(_edit_start(original, md, "q0", "0.25 0.5 -0.25 0.1 0.2 0.3"))
        with Session3(fmu.default_fmu(fmi=3), unzipdir=str(tmp)) as s:
            s.initialize()
            assert np.array_equal(s.get("q"), [0.25, 0.5, -0.25, 0.1, 0.2, 0.3])
            s.step(0.0)
            s.fmu.fmi3Reset(s.fmu.component)  # reset goes back to the edited starts
            s.initialize()
            assert np.array_equal(s.get("q"), [0.25, 0.5, -0.25, 0.1, 0.2, 0.3])
        # A start that breaks a check refuses instantiation with the variable's name.
        xml.write_text(_edit_start(original, md, "h_internal", "-1.0"))
        with pytest.raises(Exception, match="instantiate"):
            Session3(fmu.default_fmu(fmi=3), unzipdir=str(tmp))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------------- errors
def test_call_sequence_and_arguments_are_checked():
    path = fmu.default_fmu(fmi=3)
    with Session3(path) as s:
        assert s.step(0.0) == 3  # before initialization
        assert "Instantiated" in s.errors()[-1]
    with Session3(path) as s:
        s.initialize()
        c = s.fmu.component
        vr = (ctypes.c_uint * 1)(s.vr("q"))
        assert s.raw("fmi3SetFloat64")(c, vr, 1, (ctypes.c_double * 6)(), 6) == 3
        assert "output" in s.errors()[-1]
    with Session3(path) as s:
        s.initialize()
        vr = (ctypes.c_uint * 1)(s.vr("q0"))
        assert s.raw("fmi3SetFloat64")(s.fmu.component, vr, 1, (ctypes.c_double * 6)(), 6) == 3
        assert "fixed parameter" in s.errors()[-1]
    with Session3(path) as s:
        s.initialize()
        assert s.raw("fmi3DoStep")(s.fmu.component, 0.0, H, True, None, None, None, None) == 3
        assert "NULL" in s.errors()[-1]
    with Session3(path) as s:
        cats = (ctypes.c_char_p * 1)(b"logEverything")
        assert s.raw("fmi3SetDebugLogging")(s.fmu.component, True, 1, cats) == 3
        assert "unknown log category" in s.errors()[-1]
    with pytest.raises(Exception, match="instantiate"):
        Session3(path, token="{00000000-0000-0000-0000-000000000000}")


# ---------------------------------------------------------------------- importers
def test_fmu_block_closed_loop_matches_fmi2(irb):
    """The CTC loop of tests/test_cosim_fmu.py through FMUBlock, once per FMI version:
    the same log."""
    q_star = np.array([0.2, 0.3, -0.4, 0.5, 0.6, -0.7])
    logs = {}
    for fmi in (2, 3):
        params = fmu_parameters(irb)
        params["q0"] = q_star - 0.01
        params["qd0"] = np.zeros(6)
        plant = FMUBlock(fmu.default_fmu(fmi=fmi), name="plant", inputs=("tau",),
                         parameters=params)
        outer = ctl.PDOuterLoop(np.full(6, 100.0), np.full(6, 20.0), name="outer")
        inner = ctl.InverseDynamicsInnerLoop(irb, name="inner")
        d = Diagram().add(Hold(q_star), plant, outer, inner)
        for sig in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{sig}", f"outer.{sig}")
        d.connect("plant.q", "outer.q", "inner.q")
        d.connect("plant.qd", "outer.qd", "inner.qd")
        d.connect("outer.u", "inner.u")
        d.connect("inner.tau", "plant.tau")
        logs[fmi] = Master(d, H).run(0.5)
        plant.close()
    common = sorted(set(logs[2].signals) & set(logs[3].signals))
    assert {"plant.q", "plant.qd", "plant.qdd", "inner.tau", "plant.p_tip"} <= set(common)
    for key in common:
        a, b = np.asarray(logs[2].signals[key]), np.asarray(logs[3].signals[key])
        assert a.shape == b.shape and np.abs(a - b).max() <= 1e-12, key
    assert np.abs(np.asarray(logs[3].signals["plant.q"])[-1] - q_star).max() < 5e-3


def test_fmu_block_fmi3_parameters_by_fmi2_names():
    b = FMUBlock(fmu.default_fmu(fmi=3), parameters={"q0[2]": 0.4, "link[1].com": [0, 0, 0.1],
                                                     "range_policy": 0})
    assert [p.name for p in b.input_ports] == ["tau", "moment_tip", "force_tip"]
    assert {p.name: p.width for p in b.output_ports}["quat_tip"] == 4
    b.bind_step(H)
    b.reset(0.0)
    out = b.outputs(0.0, {"tau": np.zeros(6), "moment_tip": np.zeros(3),
                          "force_tip": np.zeros(3)})
    assert np.array_equal(out["q"], [0, 0.4, 0, 0, 0, 0])
    b.close()
    with pytest.raises(ValueError, match="takes 6 values"):
        FMUBlock(fmu.default_fmu(fmi=3), parameters={"q0": [0.0, 1.0]})
    with pytest.raises(ValueError, match="index out of 1..6"):
        FMUBlock(fmu.default_fmu(fmi=3), parameters={"q0[7]": 1.0})
    with pytest.raises(ValueError, match="did you mean"):
        FMUBlock(fmu.default_fmu(fmi=3), parameters={"lnk[1].mass": 1.0})


def test_cli_builds_both_versions(tmp_path):
    exe = str(Path(sys.executable).parent / "soacosim")  # the installed entry point
    out = tmp_path / "arm.fmu"
    res = subprocess.run([exe, "fmu", "build", "--fmi", "2,3", "--out", str(out)],
                         capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert read_model_description(str(out)).fmiVersion == "2.0"
    out3 = tmp_path / "arm_fmi3.fmu"
    assert read_model_description(str(out3)).fmiVersion == "3.0"
    assert validate_fmu(str(out3)) == []
    res = subprocess.run([exe, "fmu", "validate", str(out3)], capture_output=True, text=True,
                         cwd=tmp_path)
    assert res.returncode == 0 and "ModelExchange: 101 samples" in res.stdout, res.stdout
    res = subprocess.run([exe, "fmu", "build", "--fmi", "4", "--out", str(out)],
                         capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 2 and "--fmi" in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_source_fmu_compiles_from_its_build_description(tmp_path):
    """sources/ and sources/buildDescription.xml alone: the listed files compiled with the
    system c++, -Isources, no defines, give the shipped binary's numbers."""
    path = fmu.default_fmu(fmi=3)
    unzip = tmp_path / "fmu"
    extract(str(path), str(unzip))
    md = read_model_description(str(unzip))
    assert validate_fmu(str(path)) == []
    files = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert md.buildConfigurations[0].sourceFileSets[0].language == "C++17"
    assert sorted(files) == ["fmi3.cpp", "model.cpp", "soa.cpp"]
    assert (unzip / "sources" / "LICENSES.txt").is_file()
    assert (unzip / "terminalsAndIcons" / "icon.png").read_bytes()[:4] == b"\x89PNG"
    build = tmp_path / "empty"
    build.mkdir()
    shutil.copytree(unzip / "sources", build / "sources")
    lib = build / "soacosim_robot.so"
    res = subprocess.run(["c++", "-std=c++17", "-O2", "-shared", "-fPIC", "-Isources",
                          *(f"sources/{f}" for f in files), "-o", str(lib)],
                         cwd=build, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    mine = tmp_path / "mine"
    shutil.copytree(unzip, mine)
    shutil.copy(lib, mine / "binaries" / "x86_64-linux" / "soacosim_robot.so")
    runs = []
    for folder in (unzip, mine):
        with Session3(path, unzipdir=str(folder)) as s:
            s.initialize({"q0": [0.1, 0.2, -0.3, 0.4, 0.5, 0.6]})
            for k in range(1000):
                s.set("tau", 100 * np.sin(3 * k * H + np.arange(6)))
                assert s.step(k * H) <= 1
            runs.append(s.get(*OUTPUTS))
    assert np.abs(runs[0] - runs[1]).max() <= 1e-12
