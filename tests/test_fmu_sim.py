"""The robot FMU against independent oracles: the Python core integrated with RK4,
energy conservation, the pendulum's elliptic-integral period, fmpy simulate in CS/ME,
directional derivatives against central differences."""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation
from scipy.special import ellipk

import fmu
from fmu.runner import Session
from plant import Robot

Q0 = np.array([0.3, -0.4, 0.5, 0.7, -0.6, 0.9])
QD0 = np.array([0.2, -0.1, 0.3, -0.4, 0.5, -0.6])


def irb_with_friction() -> Robot:
    doc = json.loads(resources.files("plant").joinpath("data/irb6620.json").read_text())
    for k, link in enumerate(doc["links"]):
        link["viscous"] = 5.0 + k
        link["coulomb"] = 2.0 + 0.5 * k
        link["armature"] = 0.1 * (k + 1)
    return Robot.from_dict(doc)


@pytest.fixture(scope="module")
def robot() -> Robot:
    return irb_with_friction()


@pytest.fixture(scope="module")
def fmu_path(robot: Robot, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fmu.build(robot, tmp_path_factory.mktemp("fmu") / "irb_friction.fmu", q0=Q0, qd0=QD0)


def rk4_oracle(robot: Robot, x: np.ndarray, tau: np.ndarray, f_tip: np.ndarray, H: float,
               h: float) -> np.ndarray:
    """The documented integrator: floor(H/h) RK4 steps of h, then one of the remainder."""
    n = robot.dof

    def f(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x[n:], robot.forward_dynamics(x[:n], x[n:], tau, f_tip)])

    def step(x: np.ndarray, h: float) -> np.ndarray:
        k1 = f(x)
        k2 = f(x + (0.5 * h) * k1)
        k3 = f(x + (0.5 * h) * k2)
        k4 = f(x + h * k3)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    full = math.floor(H / h)
    rest = H - full * h
    for _ in range(full):
        x = step(x, h)
    if rest > 1e-9 * h:
        x = step(x, rest)
    return x


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    qt = np.array([w, x, y, z])
    return -qt if qt[0] < 0 else qt


def close(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= tol * np.maximum(1.0, np.abs(b))))


def test_validate_default_and_built(fmu_path: Path) -> None:
    assert validate_fmu(str(fmu.default_fmu())) == []
    assert validate_fmu(str(fmu_path)) == []


def test_simulate_fmu_cs_and_me(fmu_path: Path) -> None:
    out = ["q[2]", "qd[2]", "qdd[2]"]
    cs = simulate_fmu(str(fmu_path), stop_time=0.5, output_interval=1e-3, output=out)
    assert len(cs) == 501 and np.isclose(cs["time"][1], 1e-3)
    # Without Coulomb friction: sign(qd) has no event indicator, and CVode stalls on it.
    start = {"q0[2]": 0.5, "qd0[1]": 0.3}
    path = str(fmu.default_fmu())
    cs = simulate_fmu(path, stop_time=0.5, output_interval=1e-3, output=out,
                      start_values=start)
    me = simulate_fmu(path, fmi_type="ModelExchange", stop_time=0.5, start_values=start,
                      output_interval=1e-3, output=out, relative_tolerance=1e-10)
    # CVode at rtol 1e-10 against RK4 at 1 ms: both well within 1e-6 of the truth.
    assert np.allclose(me["q[2]"], cs["q[2]"], atol=1e-6)
    assert np.allclose(me["qd[2]"], cs["qd[2]"], atol=1e-5)


def test_cs_matches_python_rk4(robot: Robot, fmu_path: Path) -> None:
    n = robot.dof
    rng = np.random.default_rng(3)
    # Variable communication steps, some not multiples of h_internal (shorter last substep).
    steps = [1e-3, 1e-3, 2.5e-3, 0.7e-3, 1e-3, 3.3e-3, 1e-3] * 20
    h = 1e-3
    with Session(fmu_path) as s:
        s.initialize()
        assert np.array_equal(s.get(s.names("q")), Q0)
        x = np.concatenate([Q0, QD0])
        t = 0.0
        for H in steps:
            tau = rng.normal(0.0, 300.0, n)
            f_tip = rng.normal(0.0, 50.0, 6)
            s.set(s.names("tau"), tau)
            s.set(s.names("f_tip", 6), f_tip)
            s.fmu.doStep(t, H)
            t += H
            x = rk4_oracle(robot, x, tau, f_tip, H, h)
            got = s.get(s.names("q") + s.names("qd"))
            assert close(got, x, 1e-12), np.max(np.abs(got - x))
        q, qd = x[:n], x[n:]
        assert close(s.get(s.names("qdd")), robot.forward_dynamics(q, qd, tau, f_tip), 1e-12)
        T = robot.tip_pose(q)
        assert close(s.get(s.names("p_tip", 3)), T[:3, 3], 1e-12)
        assert close(s.get(s.names("quat_tip", 4)), quat_wxyz(T[:3, :3]), 1e-12)
        assert close(s.get(s.names("v_tip", 6)), robot.tip_twist(q, qd), 1e-12)


def test_parameters_reach_the_dynamics(robot: Robot, fmu_path: Path) -> None:
    """Setting mass, payload and gravity through FMI changes the model like the Python
    robot with the same parameters (checks the table's field mapping end to end)."""
    q, qd = Q0, QD0
    tau = np.array([100.0, -200.0, 300.0, 10.0, -20.0, 5.0])
    other = robot.with_masses(robot.masses * 1.3).with_payload(
        40.0, [0.01, 0.02, 0.15], np.diag([0.5, 0.6, 0.4]))
    with Session(fmu_path) as s:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        d = other.description()
        for k in range(robot.dof):
            s.set([f"link[{k + 1}].mass"], [d["mass"][k]])
            Ic = d["I_com"][9 * k:9 * k + 9]
            s.set([f"link[{k + 1}].{c}" for c in ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")],
                  [Ic[0], Ic[1], Ic[2], Ic[4], Ic[5], Ic[8]])
        s.set(["payload.mass", "payload.com[1]", "payload.com[2]", "payload.com[3]",
               "payload.Ixx", "payload.Iyy", "payload.Izz"],
              [40.0, 0.01, 0.02, 0.15, 0.5, 0.6, 0.4])
        s.set(s.names("tau"), tau)
        s.fmu.exitInitializationMode()
        assert close(s.get(s.names("qdd")), other.forward_dynamics(q, qd, tau), 1e-12)
        # Tunable between steps: gravity off.
        s.set(["gravity[3]"], [0.0])
        s.set(s.names("tau"), np.zeros(6))
        qdd = s.get(s.names("qdd"))
        assert not close(qdd, other.forward_dynamics(q, qd, np.zeros(6)), 1e-6)
        assert close(qdd, other.forward_dynamics(q, qd, other.gravity_torques(q)), 1e-12)


def energy_drift(h_internal: float, seconds: float = 10.0, H: float = 1e-2) -> float:
    """Max |E(t) - E(0)| over the peak kinetic energy, zero torque and friction."""
    robot = Robot.irb6620()
    path = fmu.default_fmu()
    n = robot.dof
    q0 = np.array([0.4, 0.6, -0.3, 0.8, 1.0, -0.5])
    with Session(path) as s:
        s.initialize({**dict(zip(s.names("q0"), q0, strict=True)), "h_internal": h_internal})
        e0 = sum(robot.energy(q0, np.zeros(n)))
        worst, t_max = 0.0, 0.0
        t = 0.0
        for _ in range(round(seconds / H)):
            s.fmu.doStep(t, H)
            t += H
            x = s.get(s.names("q") + s.names("qd"))
            kin, pot = robot.energy(x[:n], x[n:])
            worst = max(worst, abs(kin + pot - e0))
            t_max = max(t_max, kin)
    return worst / t_max


def test_energy_drift_fine_step() -> None:
    drift = energy_drift(1e-4)
    print(f"energy drift, h_internal = 1e-4: {drift:.3e}")
    assert drift < 1e-6


def pendulum_urdf(path: Path, mass: float, d: float, Iyy: float) -> Path:
    path.write_text(f"""<?xml version="1.0"?>
<robot name="pendulum">
  <link name="world"/>
  <joint name="hinge" type="continuous">
    <parent link="world"/><child link="bob"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="bob">
    <inertial>
      <origin xyz="0 0 {-d!r}" rpy="0 0 0"/><mass value="{mass!r}"/>
      <inertia ixx="{Iyy!r}" ixy="0" ixz="0" iyy="{Iyy!r}" iyz="0" izz="{Iyy!r}"/>
    </inertial>
  </link>
</robot>
""")
    return path


def test_pendulum_period_elliptic(tmp_path: Path) -> None:
    m, d, Ic, g = 2.0, 0.5, 0.01, 9.81
    robot = Robot.from_urdf(pendulum_urdf(tmp_path / "pendulum.urdf", m, d, Ic))
    assert robot.dof == 1
    path = fmu.build(robot, tmp_path / "pendulum.fmu", q0=[math.pi / 2], h_internal=1e-4)
    # T = 4 sqrt(I_O / (m g d)) K(k), k = sin(theta0 / 2); scipy's ellipk takes m = k^2.
    period = 4.0 * math.sqrt((Ic + m * d * d) / (m * g * d)) * ellipk(math.sin(math.pi / 4) ** 2)
    with Session(path) as s:
        s.initialize()
        t, H = 0.0, 1e-2
        while True:  # bracket the first downward zero crossing of q (at T/4)
            state = s.fmu.getFMUstate()
            s.fmu.doStep(t, H)
            if s.get(["q[1]"])[0] <= 0.0:
                break
            s.fmu.freeFMUstate(state)
            t += H

        def q_after(dt: float) -> float:
            s.fmu.setFMUstate(state)
            s.fmu.doStep(t, dt)
            return float(s.get(["q[1]"])[0])

        dt = brentq(q_after, 1e-12, H, xtol=1e-15, rtol=1e-15)
        s.fmu.freeFMUstate(state)
    measured = 4.0 * (t + dt)
    assert abs(measured / period - 1.0) <= 1e-6, (measured, period)


# ---------------------------------------------------------------------- derivatives
def central(fun, x0: np.ndarray, e: float) -> np.ndarray:
    cols = []
    for i in range(x0.size):
        dx = np.zeros_like(x0)
        dx[i] = e
        cols.append((fun(x0 + dx) - fun(x0 - dx)) / (2 * e))
    return np.array(cols).T


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1e-300, np.max(np.abs(b))))


def test_directional_derivatives_cs(robot: Robot, fmu_path: Path) -> None:
    n = robot.dof
    outs = (["q[1]"] + [f"qdd[{i + 1}]" for i in range(n)]
            + [f"v_tip[{i + 1}]" for i in range(6)])
    ins = [f"tau[{i + 1}]" for i in range(n)] + [f"f_tip[{i + 1}]" for i in range(6)]
    u0 = np.concatenate([np.linspace(-100, 100, n), np.linspace(-20, 20, 6)])
    with Session(fmu_path) as s:
        s.initialize()
        s.fmu.doStep(0.0, 1e-3)
        s.set(ins, u0)
        J = np.array([s.fmu.getDirectionalDerivative(s.refs(outs), [s.vr[i]], [1.0])
                      for i in ins]).T

        def y(u: np.ndarray) -> np.ndarray:
            s.set(ins, u)
            return s.get(outs)

        J_fd = central(y, u0, 1e-2)
        s.set(ins, u0)
        q = s.get(s.names("q"))
    assert rel_err(J, J_fd) <= 1e-6
    # Independent oracle: d qdd / d tau = M^-1, d qdd / d f_tip = -M^-1 J^T.
    Minv = np.linalg.inv(robot.mass_matrix(q))
    assert rel_err(J[1:1 + n, :n], Minv) <= 1e-10
    assert rel_err(J[1:1 + n, n:], -Minv @ robot.jacobian(q).T) <= 1e-10
    assert np.all(J[0] == 0.0) and np.all(J[1 + n:] == 0.0)


def test_directional_derivatives_me(robot: Robot, fmu_path: Path) -> None:
    n = robot.dof
    with Session(fmu_path, kind="ModelExchange") as s:
        s.initialize()
        s.fmu.enterContinuousTimeMode()
        x0 = np.concatenate([Q0, QD0])
        u = np.linspace(-50, 50, n)
        s.set(s.names("tau"), u)
        states = s.names("q") + s.names("qd")
        ders = s.names("qd") + s.names("qdd")   # der(q) = qd, der(qd) = qdd
        extra = s.names("p_tip", 3) + s.names("quat_tip", 4) + s.names("v_tip", 6)
        s.set_states(x0)
        A = np.array([s.fmu.getDirectionalDerivative(s.refs(ders + extra), [s.vr[k]], [1.0])
                      for k in states]).T
        B = np.array([s.fmu.getDirectionalDerivative(s.refs(ders), [s.vr[k]], [1.0])
                      for k in s.names("tau")]).T

        def f(x: np.ndarray) -> np.ndarray:
            s.set_states(x)
            return np.concatenate([s.derivatives(), s.get(extra)])

        A_fd = central(f, x0, 1e-6)
        s.set_states(x0)

        def g(tau: np.ndarray) -> np.ndarray:
            s.set(s.names("tau"), tau)
            return s.derivatives()

        B_fd = central(g, u, 1e-2)
    # Per block: the qdd rows and the tip rows have different scales.
    assert rel_err(A[:2 * n], A_fd[:2 * n]) <= 1e-6
    assert rel_err(A[2 * n:], A_fd[2 * n:]) <= 1e-6
    assert rel_err(B, B_fd) <= 1e-6
