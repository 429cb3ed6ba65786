"""A scenario's diagram, built in one pass: the robot and the true plant, the trajectory, the
plant FMU block (with the torque limit and any computational delay before it), the
controller blocks of the scenario's kind (scenario/controllers.py), and one wiring for every
kind, as thesis Fig. 4.1 (CTC) and Fig. 6.13 (ACTC) draw it:

    traj -> controller -> delay1 .. delayN -> [drive] -> limit -> plant
              ^                                                    |
              +------- q, qd ------ [sensors] <--------------------+
              +------- qdd (measured ideally) ---------------------+

The sensors (`[sensors]`) and the drive (`[drive]`) are there only when their sections are.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from plant import Robot

from ..core.diagram import Diagram
from .controllers import ControllerBlocks, Parts, controller_blocks, controller_sample_time
from .robots import per_joint, plant_robot, robot_of
from .schema import Scenario, ScenarioError, _where
from .trajectory import make_trajectory

# A controller input named as a trajectory output is fed by the trajectory, one named as a
# plant output by the plant; any other input is one of the factory's own links.
TRAJECTORY_SIGNALS = ("q_d", "qd_d", "qdd_d")
PLANT_SIGNALS = ("q", "qd", "qdd")
# Logged besides the connected signals: saturation flags and the estimates.
LOGGED = (("limit", "saturated"), ("actc", "m_hat"), ("actc", "pi_hat"), ("slotine", "m_hat"),
          ("actc", "inertial_hat"), ("slotine", "inertial_hat"))


def build_diagram(sc: Scenario, fmu_path: str | Path | None = None) -> tuple[Diagram, dict]:
    """The diagram of a scenario and a context dict (robot, plant, trajectory, ...).

    The context carries what the later stages of a run read instead of the scenario: the
    robots, the trajectory, the FMU, the start position, the logged signals, the
    estimates' projection bounds, the stability guard's gain margin, the torque limits, and
    what the summary record names the run by (the scenario's name, study and
    `[controller]` settings)."""
    where = _where(sc.path)
    robot = robot_of(sc)
    plant = plant_robot(sc, robot)
    traj = make_trajectory(sc, robot)
    traj.check(robot, sc["master"]["duration"])
    c = sc["controller"]
    model = robot.scaled(c["mass_factor"])
    kp = per_joint(c["kp"], robot.dof, "[controller].kp", where)
    kv = per_joint(c["kv"], robot.dof, "[controller].kv", where)
    q0, qd0 = _start(sc, traj, robot.dof, where)
    fmu_path, fmu_note = _plant_fmu(sc, robot, plant, fmu_path, where)
    plant_block = _plant_block(sc, plant, fmu_path, q0, qd0)
    limit = _torque_limit(sc, robot, where)
    delays = _delays(sc, model, q0)
    ctrl = controller_blocks(sc, Parts(model, plant, traj, q0, kp, kv, where))
    sensors, drive = _effects(sc, model, q0, qd0, where)
    d = wire(traj, plant_block, ctrl, limit, delays, sensors=sensors, drive=drive)
    context = {"robot": robot, "plant": plant, "model": model, "trajectory": traj,
               "fmu": str(fmu_path), "fmu_note": fmu_note, "q0": q0, "log": _logged(d),
               "estimate_bounds": ctrl.estimate_bounds, "gain_margin": ctrl.gain_margin,
               "torque_limits": None if limit is None else limit.limits.copy(),
               "scenario": sc.name, "study": sc.data["study"], "controller_settings": c}
    return d, context


def wire(traj: Any, plant: Any, controller: ControllerBlocks, limit: Any = None,
         delays: list[Any] | tuple[Any, ...] = (), *, sensors: Any = None,
         drive: Any = None) -> Diagram:
    """The diagram of every kind of controller: the trajectory and the plant's measurements
    (through the sensors) into the controller, its torque through the delays, the drive and
    the torque limit (each optional) into the plant. Connections are made from the plant
    backwards, so that each stage's input is known when the stage before it is connected."""
    d = Diagram()
    d.add(traj, plant)
    sink = f"{plant.name}.tau"
    if limit is not None:
        d.add(limit)
        d.connect(f"{limit.name}.tau", sink)
        sink = f"{limit.name}.tau_in"
    if drive is not None:
        d.add(drive)
        d.connect(f"{drive.name}.tau", sink)
        sink = f"{drive.name}.tau_cmd"
    measured = {}
    if sensors is not None:
        d.add(sensors)
        d.connect(f"{plant.name}.q", f"{sensors.name}.q")
        d.connect(f"{plant.name}.qd", f"{sensors.name}.qd")
        measured = {"q": f"{sensors.name}.q_meas", "qd": f"{sensors.name}.qd_meas"}
    if delays:
        d.add(*delays)
        for a, b in zip(delays, delays[1:], strict=False):
            d.connect(f"{a.name}.y", f"{b.name}.u")
        d.connect(f"{delays[-1].name}.y", sink)
        sink = f"{delays[0].name}.u"
    d.add(*controller.blocks)
    for source, signals in ((traj, TRAJECTORY_SIGNALS), (plant, PLANT_SIGNALS)):
        for s in signals:
            inputs = [f"{b.name}.{s}" for b in controller.blocks
                      if s in {p.name for p in b.input_ports}]
            if inputs:
                d.connect(measured.get(s, f"{source.name}.{s}") if source is plant
                          else f"{source.name}.{s}", *inputs)
    for a, b in controller.links:
        d.connect(a, b)
    d.connect(controller.tau, sink)
    return d


def _start(sc: Scenario, traj: Any, n: int, where: str) -> tuple[np.ndarray, Any]:
    """The plant's initial q and qd: on the trajectory (a velocity error at t = 0 kicks the
    estimates, docs/references.md §3) or at `[plant] start` at rest; plus `start_offset`."""
    q0, qd0, _ = traj.evaluate(0.0)
    start = sc["plant"]["start"]
    if isinstance(start, list):
        q0 = per_joint(start, n, "[plant].start", where)
        qd0 = np.zeros(n)
    q0 = np.asarray(q0, dtype=float) + per_joint(sc["plant"]["start_offset"], n,
                                                 "[plant].start_offset", where)
    return q0, qd0


def _plant_fmu(sc: Scenario, robot: Robot, plant: Robot, fmu_path: str | Path | None,
               where: str) -> tuple[str | Path, str | None]:
    """The plant's FMU file and what matching it to the plant noted. `[plant] fmu` is
    relative to the scenario (as `[robot] urdf`); a URDF robot with the default FMU gets the
    FMU of exactly its model. An FMU of another robot is refused: running it would simulate
    a robot the scenario does not describe; its other parameters are set from the plant."""
    import fmu as fmu_pkg

    p = sc["plant"]
    if fmu_path is None:
        fmu_path = fmu_pkg.default_fmu() if p["fmu"] == "default" else Path(p["fmu"])
        if not Path(fmu_path).is_absolute() and sc.path is not None:
            fmu_path = sc.path.parent / fmu_path
        if (sc["robot"]["model"] != "irb6620" or p["urdf"]) and p["fmu"] == "default":
            fmu_path = _urdf_fmu(robot)
    try:
        fmu_note = fmu_pkg.match_robot(fmu_path, plant)
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    if fmu_note:
        logging.getLogger(__name__).info("%s: %s", where, fmu_note)
    return fmu_path, fmu_note


def _plant_block(sc: Scenario, plant: Robot, fmu_path: str | Path, q0: np.ndarray,
                 qd0: Any) -> Any:
    """The FMU block "plant": the FMU with the true plant's parameters and start state."""
    from ..core.fmu_block import FMUBlock

    params = fmu_parameters(plant)
    params["q0"] = q0
    params["qd0"] = np.asarray(qd0, dtype=float)
    if sc["plant"]["h_internal"] > 0:
        params["h_internal"] = sc["plant"]["h_internal"]
    return FMUBlock(fmu_path, name="plant", inputs=("tau",), parameters=params)


def _torque_limit(sc: Scenario, robot: Robot, where: str) -> Any:
    """The torque-limit block "limit" of `[limits] torque` (the robot's, a list), or None."""
    import controllers as ctl

    lim = sc["limits"]["torque"]
    if lim is False:
        return None
    return (ctl.TorqueLimit.for_robot(robot) if lim is True else
            ctl.TorqueLimit(per_joint(lim, robot.dof, "[limits].torque", where)))


def _delays(sc: Scenario, model: Robot, q0: np.ndarray) -> list[Any]:
    """A computational delay of whole samples (the analysis's `delay`, cosim/analysis): the
    torque computed at t_k reaches the plant at t_{k+delay}; before that the plant gets the
    model's gravity torque at the start."""
    if sc["master"]["delay"] <= 0:
        return []
    from ..core.library import UnitDelay

    return [UnitDelay(model.dof, name=f"delay{i + 1}", initial=model.gravity_torques(q0))
            for i in range(sc["master"]["delay"])]


def _effects(sc: Scenario, model: Robot, q0: np.ndarray, qd0: Any,
             where: str) -> tuple[Any, Any]:
    """The sensor block "sensors" of `[sensors]` and the drive block "drive" of `[drive]`
    (None where the section is off), at the controller's sample time. The sensors start
    on the plant's start state; the drive starts at the model's gravity torque there, as
    the computational delays do (_delays)."""
    import controllers as ctl

    n, ts = model.dof, controller_sample_time(sc)
    s, dr = sc["sensors"], sc["drive"]
    sensors = drive = None
    if s["enabled"]:
        with _section_error("sensors", where):
            sensors = ctl.JointSensors(
                n, resolution=s["resolution"], counts_per_rev=s["counts_per_rev"],
                gear_ratio=s["gear_ratio"], noise_std=s["noise_std"],
                velocity_noise_std=s["velocity_noise_std"], delay_steps=s["delay_steps"],
                velocity=s["velocity"], cutoff_hz=s["cutoff_hz"], seed=s["seed"],
                sample_time=ts, q0=q0, qd0=np.asarray(qd0, dtype=float))
    if dr["enabled"]:
        with _section_error("drive", where):
            drive = ctl.TorqueDrive(n, dr["bandwidth_hz"], order=dr["order"],
                                    damping=dr["damping"], sample_time=ts,
                                    tau0=model.gravity_torques(q0))
    return sensors, drive


@contextlib.contextmanager
def _section_error(section: str, where: str) -> Iterator[None]:
    """A block's ValueError (a per-joint list of the wrong length, mostly) as the
    scenario's error, naming the section."""
    try:
        yield
    except ValueError as exc:
        raise ScenarioError(f"{where}: [{section}]: {exc}") from None


def _logged(d: Diagram) -> list[str]:
    """The outputs of `LOGGED` that the diagram's blocks have."""
    return [f"{b}.{p}" for b, p in LOGGED
            if b in d.blocks and p in {q.name for q in d.blocks[b].output_ports}]


def _urdf_fmu(robot: Robot) -> Path:
    """An FMU of `robot` in a temporary folder removed at exit."""
    import atexit
    import shutil
    import tempfile

    import fmu as fmu_pkg

    folder = tempfile.mkdtemp(prefix="soacosim_urdf_fmu_")
    atexit.register(shutil.rmtree, folder, True)
    return fmu_pkg.build(robot, Path(folder) / f"{robot.name}.fmu")


def fmu_parameters(robot: Robot) -> dict[str, Any]:
    """FMU parameter values (names of fmu/variables.py) that make the FMU this robot."""
    params: dict[str, Any] = {}
    iu = np.triu_indices(3)
    names = ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
    for k in range(robot.dof):
        link = robot.link(k)
        params[f"link[{k + 1}].mass"] = link["mass"]
        params[f"link[{k + 1}].com"] = link["com"]
        for name, value in zip(names, link["inertia"][iu], strict=True):
            params[f"link[{k + 1}].{name}"] = value
    pay = robot.payload
    params["payload.mass"] = pay.mass
    params["payload.com"] = pay.com
    for name, value in zip(names, pay.inertia[iu], strict=True):
        params[f"payload.{name}"] = value
    visc, coul = robot.friction
    for k in range(robot.dof):
        params[f"joint[{k + 1}].viscous"] = visc[k]
        params[f"joint[{k + 1}].coulomb"] = coul[k]
        params[f"joint[{k + 1}].armature"] = robot.armature[k]
    params["gravity"] = robot.gravity
    return params
