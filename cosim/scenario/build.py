"""A scenario's diagram: the robot and plant, the trajectory, the controller blocks and the
plant FMU, wired as in thesis Fig. 4.1 (CTC) and Fig. 6.13 (ACTC)."""

from __future__ import annotations

import copy
import hashlib
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from plant import Robot

from ..core.diagram import Diagram
from .schema import Scenario, ScenarioError, _where


def robot_of(sc: Scenario) -> Robot:
    r, p = sc["robot"], sc["plant"]
    if r["model"] == "irb6620" and not p["urdf"]:
        return Robot.irb6620()
    where = _where(sc.path)
    if p["urdf"] and r["urdf"] and p["urdf"] != r["urdf"]:
        raise ScenarioError(f"{where}: [plant].urdf and [robot].urdf name different files; "
                            "give one")
    urdf = Path(p["urdf"] or r["urdf"])
    if not urdf.is_absolute() and sc.path is not None:
        urdf = sc.path.parent / urdf
    for key in ("lock", "estimate_inertia"):
        if not isinstance(p[key], dict):
            raise ScenarioError(f"{where}: [plant].{key} must be a table, e.g. "
                                + ("{ joint = 0.5 }" if key == "lock" else
                                   "{ total_mass = 20.0 }") + f", got {p[key]!r}")
    try:
        return Robot.from_urdf(urdf, tip=p["tip"] or None, lock=p["lock"],
                               estimate_inertia=p["estimate_inertia"] or None)
    except ValueError as exc:
        raise ScenarioError(f"{where}: [plant].urdf: {exc}") from None


def _per_joint(value: Any, n: int, field: str, where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 or arr.shape == (1,):
        return np.full(n, float(arr.reshape(-1)[0]))
    if arr.shape != (n,):
        raise ScenarioError(f"{where}: {field} needs 1 or {n} values, got {arr.size}")
    return arr


def plant_robot(sc: Scenario, robot: Robot) -> Robot:
    """The true plant: the robot with the scenario's mass factor, payload and friction."""
    p = sc["plant"]
    where = _where(sc.path)
    plant = robot.scaled(p["mass_factor"]) if p["mass_factor"] != 1.0 else robot
    link_factor = _per_joint(p["link_mass_factor"], robot.dof, "[plant].link_mass_factor", where)
    if np.any(link_factor != 1.0):  # per-link mass errors (each inertia scales with its mass)
        plant = plant.with_masses(plant.masses * link_factor)
    if p["payload_mass"] > 0:
        inertia = None
        if p["payload_inertia"] is not None:  # principal moments about the CoM, flange axes
            inertia = np.diag(_per_joint(p["payload_inertia"], 3, "[plant].payload_inertia",
                                         where))
        plant = plant.with_payload(p["payload_mass"], p["payload_com"], inertia)
    visc = _per_joint(p["viscous"], robot.dof, "[plant].viscous", where)
    coul = _per_joint(p["coulomb"], robot.dof, "[plant].coulomb", where)
    if np.any(visc) or np.any(coul):
        plant = plant._replace(viscous=visc, coulomb=coul)
    return plant


# Per process, what building a diagram repeats across the runs of a study or sweep on one
# worker and costs most: the preset ellipse of a robot (its 401 inverse-kinematics nodes,
# ~0.5 s) and the stability guard of an adaptive run (~0.1 s). Keyed by every number they
# depend on (floats by their exact repr), so a hit gives the same floats as computing again.
_ELLIPSE_PRESETS: dict[str, Any] = {}
_GUARDS: dict[str, float] = {}


def _robot_key(robot: Robot) -> str:
    """A digest of everything that defines `robot` (geometry, inertial parameters, friction,
    payload, gravity, limits, names): the generator's input for its FMU."""
    import fmu as fmu_pkg

    text = json.dumps(fmu_pkg.spec_from_robot(robot), sort_keys=True,
                      default=lambda o: np.asarray(o).tolist())
    return hashlib.sha256(text.encode()).hexdigest()


def _ellipse_preset(robot: Robot) -> Any:
    """`EllipseTrajectory.irb6620_default(robot)`, solved once per process and robot; each
    call gets its own copy (a block's output arrays are its own) sharing only `robot`."""
    import controllers as ctl

    key = _robot_key(robot)
    base = _ELLIPSE_PRESETS.get(key)
    if base is None:
        base = _ELLIPSE_PRESETS[key] = ctl.EllipseTrajectory.irb6620_default(robot)
    return copy.deepcopy(base, {id(base._robot): robot})


def make_trajectory(sc: Scenario, robot: Robot) -> Any:
    import controllers as ctl

    t = sc["trajectory"]
    where = _where(sc.path)
    if t["type"] == "sines":
        base = ctl.JointSines.irb6620_default() if t["preset"] == "irb6620" else None
        fields = {}
        for key in ("amplitude", "frequency_hz", "phase", "offset"):
            if t[key] is not None:
                fields[key] = _per_joint(t[key], robot.dof, f"[trajectory].{key}", where)
            elif base is not None:
                fields[key] = np.asarray(base.parameters[key], dtype=float)
            elif key in ("amplitude", "frequency_hz"):
                raise ScenarioError(f"{where}: [trajectory].{key} is required with preset = "
                                    "'none'")
        return ctl.JointSines(name="traj", **fields)
    if t["type"] == "ellipse":
        fields = ("centre", "semi_axes", "period")
        if t["preset"] == "none":
            missing = [k for k in fields + ("normal",) if t[k] is None]
            if missing:
                raise ScenarioError(f"{where}: [trajectory].{missing[0]} is required with "
                                    "preset = 'none'")
            return ctl.EllipseTrajectory(robot, t["centre"], t["semi_axes"], t["period"],
                                         normal=t["normal"], name="traj")
        base = _ellipse_preset(robot)
        if all(t[k] is None for k in fields + ("normal",)):
            return base
        # Fields not given come from the preset, with its IK seed and tool orientation.
        p = base.parameters
        kwargs: dict[str, Any] = {k: (t[k] if t[k] is not None else p[k]) for k in fields}
        if t["normal"] is not None:
            kwargs["normal"] = t["normal"]
        else:
            kwargs["axes"] = (p["u"], p["v"])
        return ctl.EllipseTrajectory(robot, kwargs.pop("centre"), kwargs.pop("semi_axes"),
                                     kwargs.pop("period"), orientation=p["orientation"],
                                     q_seed=p["q_seed"], name="traj", **kwargs)
    if t["type"] in ("fourier", "excitation"):
        try:
            if t["type"] == "fourier":
                q0 = 0.0 if t["q0"] is None else t["q0"]
                return ctl.FourierTrajectory(t["a"], t["b"], t["omega_f"], q0, name="traj")
            from .trajectory_files import load_trajectory, resolve

            return load_trajectory(resolve(t["file"], sc.path), robot.dof, name="traj")
        except ValueError as exc:
            raise ScenarioError(f"{where}: [trajectory]: {exc}") from None
    if t["times"] is None or t["waypoints"] is None:
        raise ScenarioError(f"{where}: [trajectory] type 'quintic' needs times and waypoints")
    return ctl.QuinticWaypoints(t["times"], t["waypoints"], name="traj")


def build_diagram(sc: Scenario, fmu_path: str | Path | None = None) -> tuple[Diagram, dict]:
    """The diagram of a scenario and a context dict (robot, plant, trajectory, ...)."""
    import controllers as ctl
    import fmu as fmu_pkg

    from ..core.fmu_block import FMUBlock

    where = _where(sc.path)
    robot = robot_of(sc)
    plant = plant_robot(sc, robot)
    traj = make_trajectory(sc, robot)
    duration = sc["master"]["duration"]
    traj.check(robot, duration)
    c = sc["controller"]
    model = robot.scaled(c["mass_factor"])
    n = robot.dof
    kp = _per_joint(c["kp"], n, "[controller].kp", where)
    kv = _per_joint(c["kv"], n, "[controller].kv", where)
    # Start on the trajectory: a velocity error at t = 0 kicks the estimates
    # (docs/references.md §3).
    q0, qd0, _ = traj.evaluate(0.0)
    start = sc["plant"]["start"]
    if isinstance(start, list):
        q0 = _per_joint(start, n, "[plant].start", where)
        qd0 = np.zeros(n)
    q0 = np.asarray(q0, dtype=float) + _per_joint(sc["plant"]["start_offset"], n,
                                                   "[plant].start_offset", where)
    if fmu_path is None:
        fmu_path = fmu_pkg.default_fmu() if sc["plant"]["fmu"] == "default" else Path(
            sc["plant"]["fmu"])
        if not Path(fmu_path).is_absolute() and sc.path is not None:  # as [robot].urdf
            fmu_path = sc.path.parent / fmu_path
        if ((sc["robot"]["model"] != "irb6620" or sc["plant"]["urdf"])
                and sc["plant"]["fmu"] == "default"):
            fmu_path = _urdf_fmu(robot)  # the FMU of exactly this model
    try:  # issue 9: an FMU of another robot is refused; other parameters are set
        fmu_note = fmu_pkg.match_robot(fmu_path, plant)
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    if fmu_note:
        logging.getLogger(__name__).info("%s: %s", where, fmu_note)
    params = fmu_parameters(plant)
    params["q0"] = q0
    params["qd0"] = np.asarray(qd0, dtype=float)
    if sc["plant"]["h_internal"] > 0:
        params["h_internal"] = sc["plant"]["h_internal"]
    plant_block = FMUBlock(fmu_path, name="plant", inputs=("tau",), parameters=params)
    d = Diagram()
    d.add(traj, plant_block)
    lim = sc["limits"]["torque"]
    limit = None
    if lim is not False:
        limit = (ctl.TorqueLimit.for_robot(robot) if lim is True else
                 ctl.TorqueLimit(_per_joint(lim, n, "[limits].torque", where)))
        d.add(limit)
        d.connect("limit.tau", "plant.tau")
    tau_sink = "limit.tau_in" if limit is not None else "plant.tau"
    if sc["master"]["delay"] > 0:
        # A computational delay of whole samples (the analysis's `delay`, cosim/analysis):
        # the torque computed at t_k reaches the plant at t_{k+delay}; before that the
        # plant gets the model's gravity torque at the start.
        from ..core.library import UnitDelay

        chain = [UnitDelay(n, name=f"delay{i + 1}", initial=model.gravity_torques(q0))
                 for i in range(sc["master"]["delay"])]
        d.add(*chain)
        for a, b in zip(chain, chain[1:], strict=False):
            d.connect(f"{a.name}.y", f"{b.name}.u")
        d.connect(f"{chain[-1].name}.y", tau_sink)
        tau_sink = f"{chain[0].name}.u"
    kind = c["type"]
    gain_margin = None
    # The adaptive laws' Euler update runs at [controller].sample_time, by default at every
    # master step (check() made it a whole multiple of the step).
    sample_time = c["sample_time"] if c["sample_time"] is not None else sc["master"]["step"]
    if kind == "ctc":
        outer = ctl.PDOuterLoop(kp, kv, name="outer")
        inner = ctl.InverseDynamicsInnerLoop(model, name="inner")
        d.add(outer, inner)
        for s in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{s}", f"outer.{s}")
        d.connect("plant.q", "outer.q", "inner.q")
        d.connect("plant.qd", "outer.qd", "inner.qd")
        d.connect("outer.u", "inner.u")
        d.connect("inner.tau", tau_sink)
    elif kind == "actc" and c["estimate"] == "payload":
        # the model has no payload; its ten parameters are estimated (docs/references.md §3)
        actc = ctl.PayloadAdaptiveCTC(model, kp, kv, forgetting=c["forgetting"],
                                      ls_prior=c["ls_prior"], name="actc")
        d.add(actc)
        for s in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{s}", f"actc.{s}")
        d.connect("plant.q", "actc.q")
        d.connect("plant.qd", "actc.qd")
        d.connect("plant.qdd", "actc.qdd")
        d.connect("actc.tau", tau_sink)
    elif kind == "actc":
        m_nom = model.masses
        inertial = c["estimate"] == "inertial"
        # The controller knows only its own model: gains and bounds scale with its masses.
        gamma = (ctl.AdaptiveCTC.gamma_scaled(m_nom, gamma=c["gamma"])
                 if c["gamma_mode"] == "scaled" else c["gamma"])
        if c["adaptation"] == "composite" and c["gamma"] == 0:
            gamma = 0.0
        # estimate = "inertial": every pseudo-inertia kept > 0 replaces the bounds
        bounds = None if inertial else (c["m_min_factor"] * m_nom, c["m_max_factor"] * m_nom)
        actc = ctl.AdaptiveCTC(model, kp, kv, gamma, m_min=bounds and bounds[0],
                               m_max=bounds and bounds[1],
                               sigma=c["sigma"], adaptation=c["adaptation"],
                               forgetting=c["forgetting"], ls_prior=c["ls_prior"],
                               sample_time=sample_time, estimate=c["estimate"],
                               name="actc")
        d.add(actc)
        # The guard's bound is the masses law's (controllers.sampled_gain_limit); the
        # natural law of estimate = "inertial" has another, not derived: no guard.
        if not (c["adaptation"] == "composite" and c["gamma"] == 0) and not inertial:
            gain_margin = _gain_guard(sc, plant, kp, kv, gamma, traj, where)
        for s in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{s}", f"actc.{s}")
        d.connect("plant.q", "actc.q")
        d.connect("plant.qd", "actc.qd")
        d.connect("plant.qdd", "actc.qdd")
        d.connect("actc.tau", tau_sink)
    elif kind == "slotine":
        m_nom = model.masses
        lam = _per_joint(c["lambda"], n, "[controller].lambda", where)
        # K_D scaled by the model's inertia (K_D,i = kd_inertia M_hat_ii(q0)): a plain
        # K_D = K_v = 20 is negligible on joints with M_ii of 300-470 kg m^2 (issue 12).
        kd = (_per_joint(c["kd"], n, "[controller].kd", where) if c["kd"] is not None
              else c["kd_inertia"] * np.diag(model.mass_matrix(q0)))
        composite = c["adaptation"] == "composite"  # estimate = "inertial" only (checked)
        gamma = (0.0 if composite else ctl.AdaptiveCTC.gamma_scaled(m_nom, gamma=c["gamma"])
                 if c["gamma_mode"] == "scaled" else c["gamma"])
        bounds = (None if c["estimate"] == "inertial" else
                  (c["m_min_factor"] * m_nom, c["m_max_factor"] * m_nom))
        extra = ({"adaptation": "composite", "forgetting": c["forgetting"],
                  "ls_prior": c["ls_prior"]} if composite else {})
        sl = ctl.SlotineLi(model, lam, kd, gamma, m_min=bounds and bounds[0],
                           m_max=bounds and bounds[1], sigma=c["sigma"],
                           sample_time=sample_time, estimate=c["estimate"], name="slotine",
                           **extra)
        d.add(sl)
        for s in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{s}", f"slotine.{s}")
        d.connect("plant.q", "slotine.q")
        d.connect("plant.qd", "slotine.qd")
        d.connect("slotine.tau", tau_sink)
    else:  # pd
        pd = ctl.PDGravity(model, kp, kv, name="pd")
        d.add(pd)
        for s in ("q_d", "qd_d"):
            d.connect(f"traj.{s}", f"pd.{s}")
        d.connect("plant.q", "pd.q")
        d.connect("plant.qd", "pd.qd")
        d.connect("pd.tau", tau_sink)
    # Logged besides the connected signals: saturation flags and mass estimates.
    if kind in ("ctc", "pd") or (kind == "actc" and c["estimate"] == "payload"):
        bounds = None
    log = [f"{b}.{p}" for b, p in (("limit", "saturated"), ("actc", "m_hat"),
                                    ("actc", "pi_hat"), ("slotine", "m_hat"),
                                    ("actc", "inertial_hat"), ("slotine", "inertial_hat"))
           if b in d.blocks and p in {q.name for q in d.blocks[b].output_ports}]
    context = {"robot": robot, "plant": plant, "model": model, "trajectory": traj,
               "fmu": str(fmu_path), "fmu_note": fmu_note, "q0": q0, "log": log,
               "estimate_bounds": bounds, "gain_margin": gain_margin,
               "torque_limits": None if limit is None else limit.limits.copy()}
    return d, context


def _urdf_fmu(robot: Robot) -> Path:
    """An FMU of `robot` in a temporary folder removed at exit."""
    import atexit
    import shutil
    import tempfile

    import fmu as fmu_pkg

    folder = tempfile.mkdtemp(prefix="soacosim_urdf_fmu_")
    atexit.register(shutil.rmtree, folder, True)
    return fmu_pkg.build(robot, Path(folder) / f"{robot.name}.fmu")


GUARD_SAMPLES = 41


def _gain_guard(sc: Scenario, plant: Robot, kp: np.ndarray, kv: np.ndarray, gamma: Any,
                traj: Any, where: str) -> float:
    """The stability guard of the sampled ACTC update (docs/references.md §3): the factor
    by which the gradient gain could grow before the sampled loop, frozen along the
    desired trajectory at the estimates' converged point (the plant's masses), turns
    unstable (`controllers.sampled_gain_limit`). Below 1 the gain is above the bound:
    warn, and the run will most likely be flagged diverged."""
    import warnings

    import controllers as ctl

    times = np.linspace(0.0, sc["master"]["duration"], GUARD_SAMPLES)
    sampled = traj.sample(times)
    step = sc["master"]["step"]
    key = hashlib.sha256("|".join(
        [_robot_key(plant), repr(step)] + [np.asarray(a, dtype=float).tobytes().hex()
                                           for a in (kp, kv, gamma, *sampled)]).encode()
    ).hexdigest()
    margin = _GUARDS.get(key)
    if margin is None:
        margin = _GUARDS[key] = ctl.sampled_gain_limit(
            plant, kp, kv, gamma, zip(*sampled, strict=True), step)
    if margin < 1.0:
        warnings.warn(f"{where}: [controller].gamma is {1.0 / margin:.2g}x above the stable "
                      f"gain of the sampled adaptive update at [master].step = "
                      f"{sc['master']['step']} s (docs/references.md §3); expect the "
                      f"estimates to diverge", stacklevel=3)
    return margin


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
