"""Scenario files (TOML): robot, plant parameters, trajectory, controller, limits, master.

A scenario is checked field by field before anything runs; an error gives the field
path and the allowed values. `build_diagram` turns it into a diagram of the plant FMU
and the controller blocks, wired as in thesis Fig. 4.1 (CTC) and Fig. 6.13 (ACTC).
See docs/scenarios.md for every field.
"""

from __future__ import annotations

import copy
import difflib
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    try:
        import tomli as tomllib
    except ImportError:  # pragma: no cover
        tomllib = None

from plant import Robot

from .diagram import Diagram

SCENARIO_DIR = Path(__file__).with_name("scenarios")


class ScenarioError(ValueError):
    """A bad scenario field: the message starts with the file and the field path."""


_ANY_NUMBERS = "a number or a list of numbers"

# field -> (default, kind, allowed); kind: str | float | int | bool | vec | any
SCHEMA: dict[str, dict[str, tuple[Any, str, tuple[Any, ...] | None]]] = {
    "": {
        "name": ("", "str", None),
        "description": ("", "str", None),
        "study": ("custom", "str", ("joint", "operational", "custom")),
    },
    "robot": {
        "model": ("irb6620", "str", ("irb6620", "urdf")),
        "urdf": ("", "str", None),
    },
    "plant": {
        "mass_factor": (1.0, "float", None),
        "fmu": ("default", "str", None),
        "payload_mass": (0.0, "float", None),
        "payload_com": ([0.0, 0.0, 0.0], "vec", None),
        "viscous": (0.0, "vec", None),
        "coulomb": (0.0, "vec", None),
        "h_internal": (0.0, "float", None),
        "start": ("trajectory", "any", None),
        "start_offset": (0.0, "vec", None),
    },
    "trajectory": {
        "type": ("sines", "str", ("sines", "ellipse", "quintic")),
        "preset": ("irb6620", "str", ("irb6620", "none")),
        "amplitude": (None, "vec", None),
        "frequency_hz": (None, "vec", None),
        "phase": (None, "vec", None),
        "offset": (None, "vec", None),
        "centre": (None, "vec", None),
        "semi_axes": (None, "vec", None),
        "normal": (None, "vec", None),
        "period": (None, "float", None),
        "times": (None, "vec", None),
        "waypoints": (None, "list", None),
    },
    "controller": {
        "type": ("ctc", "str", ("ctc", "actc", "pd", "slotine")),
        "mass_factor": (1.0, "float", None),
        "kp": (100.0, "vec", None),
        "kv": (20.0, "vec", None),
        "gamma": (500.0, "float", None),
        "gamma_mode": ("thesis", "str", ("thesis", "scaled")),
        "m_min_factor": (0.1, "float", None),
        "m_max_factor": (10.0, "float", None),
        "sigma": (0.0, "float", None),
        "lambda": (10.0, "vec", None),
        "kd": (None, "vec", None),
    },
    "limits": {
        "torque": (True, "any", None),
    },
    "master": {
        "step": (1e-3, "float", None),
        "duration": (10.0, "float", None),
        "log_every": (1, "int", None),
    },
}


@dataclass
class Scenario:
    """A checked scenario: `data[section][field]` with every default filled in."""

    data: dict[str, Any]
    path: Path | None = None

    @property
    def name(self) -> str:
        return self.data["name"]

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.data[section]

    def with_changes(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some fields replaced, e.g. with_changes(controller={"type": "actc"})."""
        raw = copy.deepcopy(self.data)
        for sec, fields in sections.items():
            if sec in ("name", "description", "study"):
                raw[sec] = fields
            elif not isinstance(fields, dict):
                raise ScenarioError(f"with_changes: [{sec}] takes a dict of fields, got "
                                    f"{fields!r}")
            else:
                raw.setdefault(sec, {}).update(fields)
        return check(raw, self.path)


def _where(path: Path | None) -> str:
    return f"scenario {path.name}" if path else "scenario"


def check(raw: dict[str, Any], path: Path | None = None) -> Scenario:
    """Validate a parsed scenario, filling defaults; ScenarioError names the field."""
    where = _where(path)
    data: dict[str, Any] = {}
    sections = [s for s in SCHEMA if s]
    for key in raw:
        if key not in SCHEMA[""] and key not in sections:
            close = difflib.get_close_matches(key, sections + list(SCHEMA[""]), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ScenarioError(f"{where}: unknown field {key!r}{hint}; allowed: "
                                f"{', '.join(list(SCHEMA['']) + sections)}")
    for key, spec in SCHEMA[""].items():
        data[key] = _value(raw.get(key, spec[0]), spec, key, where)
    if not data["name"]:
        data["name"] = path.stem if path else "scenario"
    for sec in sections:
        given = raw.get(sec, {})
        if not isinstance(given, dict):
            raise ScenarioError(f"{where}: [{sec}] must be a table")
        for key in given:
            if key not in SCHEMA[sec]:
                close = difflib.get_close_matches(key, list(SCHEMA[sec]), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ScenarioError(f"{where}: unknown field [{sec}].{key}{hint}; allowed: "
                                    f"{', '.join(SCHEMA[sec])}")
        data[sec] = {key: _value(given.get(key, spec[0]), spec, f"[{sec}].{key}", where)
                     for key, spec in SCHEMA[sec].items()}
    m = data["master"]
    for key in ("step", "duration"):
        if m[key] <= 0:
            raise ScenarioError(f"{where}: [master].{key} must be > 0, got {m[key]}")
    if m["log_every"] < 1:
        raise ScenarioError(f"{where}: [master].log_every must be >= 1, got {m['log_every']}")
    for sec, key in (("plant", "mass_factor"), ("controller", "mass_factor")):
        if data[sec][key] <= 0:
            raise ScenarioError(f"{where}: [{sec}].{key} must be > 0, got {data[sec][key]}")
    p = data["plant"]
    for key in ("payload_mass", "h_internal"):
        if p[key] < 0:
            raise ScenarioError(f"{where}: [plant].{key} must be >= 0 (0 = none / the FMU's "
                                f"default), got {p[key]}")
    for key in ("viscous", "coulomb"):
        if np.any(np.asarray(p[key]) < 0):
            raise ScenarioError(f"{where}: [plant].{key} must be >= 0, got {p[key]}")
    tr = data["trajectory"]
    if tr["period"] is not None and tr["period"] <= 0:
        raise ScenarioError(f"{where}: [trajectory].period must be > 0, got {tr['period']}")
    if tr["frequency_hz"] is not None and np.any(np.asarray(tr["frequency_hz"]) < 0):
        raise ScenarioError(f"{where}: [trajectory].frequency_hz must be >= 0, got "
                            f"{tr['frequency_hz']}")
    if tr["semi_axes"] is not None and (np.size(tr["semi_axes"]) != 2 or
                                        np.any(np.asarray(tr["semi_axes"]) <= 0)):
        raise ScenarioError(f"{where}: [trajectory].semi_axes must be two lengths > 0, got "
                            f"{tr['semi_axes']}")
    c = data["controller"]
    for key in ("kp", "kv", "lambda"):
        if np.any(np.asarray(c[key]) <= 0):
            raise ScenarioError(f"{where}: [controller].{key} must be > 0, got {c[key]}")
    if c["gamma"] <= 0:
        raise ScenarioError(f"{where}: [controller].gamma must be > 0, got {c['gamma']}")
    if not 0 < c["m_min_factor"] < c["m_max_factor"]:
        raise ScenarioError(
            f"{where}: need 0 < [controller].m_min_factor < m_max_factor, got "
            f"{c['m_min_factor']} and {c['m_max_factor']}")
    if data["robot"]["model"] == "urdf" and not data["robot"]["urdf"]:
        raise ScenarioError(f"{where}: [robot].model = 'urdf' needs [robot].urdf = 'file.urdf'")
    lim = data["limits"]["torque"]
    if not isinstance(lim, bool | list):
        raise ScenarioError(f"{where}: [limits].torque must be true, false or a list of "
                            f"numbers, got {lim!r}")
    if isinstance(lim, list):
        data["limits"]["torque"] = _value(lim, (None, "list", None), "[limits].torque", where)
        if np.any(np.asarray(data["limits"]["torque"]) <= 0):
            raise ScenarioError(f"{where}: [limits].torque must be > 0, got {lim}")
    start = data["plant"]["start"]
    if not (start == "trajectory" or isinstance(start, list)):
        raise ScenarioError(f"{where}: [plant].start must be 'trajectory' or a list of joint "
                            f"positions, got {start!r}")
    if isinstance(start, list):
        data["plant"]["start"] = _value(start, (None, "list", None), "[plant].start", where)
    return Scenario(data, path)


def _value(value: Any, spec: tuple[Any, str, tuple[Any, ...] | None], field: str,
           where: str) -> Any:
    default, kind, allowed = spec
    if value is None:
        return None
    if kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: {field} must be a string, got {value!r}")
        if allowed and value not in allowed:
            raise ScenarioError(f"{where}: {field} = {value!r}; allowed values: "
                                f"{', '.join(allowed)}")
        return value
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise ScenarioError(f"{where}: {field} must be a finite number, got {value!r}")
        return float(value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: {field} must be an integer, got {value!r}")
        return value
    if kind in ("vec", "list"):
        items = value if isinstance(value, list) else [value]
        if kind == "list" and not isinstance(value, list):
            raise ScenarioError(f"{where}: {field} must be a list of numbers, got {value!r}")
        flat = [x for item in items for x in (item if isinstance(item, list) else [item])]
        for i, x in enumerate(flat):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise ScenarioError(f"{where}: {field} must be {_ANY_NUMBERS}; element {i} "
                                    f"is {x!r}")
        arr = np.asarray(value, dtype=object)
        if kind == "list":
            try:
                num = np.asarray(value, dtype=float)
            except ValueError:
                raise ScenarioError(f"{where}: {field} rows must have equal lengths") from None
            if not np.all(np.isfinite(num)):
                raise ScenarioError(f"{where}: {field} must be finite, got {value!r}")
            return num.tolist()
        try:
            num = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ScenarioError(f"{where}: {field} must be {_ANY_NUMBERS}, got {value!r}") from None
        if arr.ndim > 1 or not np.all(np.isfinite(num)):
            raise ScenarioError(f"{where}: {field} must be {_ANY_NUMBERS} (finite), got {value!r}")
        return num.tolist() if num.ndim else float(num)
    return value


def load(path: str | Path) -> Scenario:
    """Read and check a scenario file. A bare name is looked up in the shipped scenarios."""
    p = Path(path)
    if not p.exists() and (SCENARIO_DIR / f"{p.name}.toml").exists():
        p = SCENARIO_DIR / f"{p.name}.toml"
    if not p.exists():
        shipped = ", ".join(sorted(f.stem for f in SCENARIO_DIR.glob("*.toml")))
        raise ScenarioError(f"no scenario file {path} (shipped scenarios: {shipped})")
    if tomllib is None:  # pragma: no cover
        raise ScenarioError("reading TOML on Python 3.10 needs the 'tomli' package")
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{_where(p)}: not valid TOML: {exc}") from None
    return check(raw, p)


def shipped() -> list[Path]:
    """The scenario files that come with the package."""
    return sorted(SCENARIO_DIR.glob("*.toml"))


# ---------------------------------------------------------------------- building
def robot_of(sc: Scenario) -> Robot:
    r = sc["robot"]
    if r["model"] == "irb6620":
        return Robot.irb6620()
    urdf = Path(r["urdf"])
    if not urdf.is_absolute() and sc.path is not None:
        urdf = sc.path.parent / urdf
    return Robot.from_urdf(urdf)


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
    if p["payload_mass"] > 0:
        plant = plant.with_payload(p["payload_mass"], p["payload_com"])
    visc = _per_joint(p["viscous"], robot.dof, "[plant].viscous", where)
    coul = _per_joint(p["coulomb"], robot.dof, "[plant].coulomb", where)
    if np.any(visc) or np.any(coul):
        plant = plant._replace(viscous=visc, coulomb=coul)
    return plant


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
        base = ctl.EllipseTrajectory.irb6620_default(robot)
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
    if t["times"] is None or t["waypoints"] is None:
        raise ScenarioError(f"{where}: [trajectory] type 'quintic' needs times and waypoints")
    return ctl.QuinticWaypoints(t["times"], t["waypoints"], name="traj")


def build_diagram(sc: Scenario, fmu_path: str | Path | None = None) -> tuple[Diagram, dict]:
    """The diagram of a scenario and a context dict (robot, plant, trajectory, ...)."""
    import controllers as ctl
    import fmu as fmu_pkg

    from .fmu_block import FMUBlock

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
        if sc["robot"]["model"] != "irb6620" and sc["plant"]["fmu"] == "default":
            raise ScenarioError(f"{where}: a URDF robot needs [plant].fmu = 'file.fmu' "
                                "(build it with `soacosim fmu build --urdf ...`)")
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
    kind = c["type"]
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
    elif kind == "actc":
        m_nom = model.masses
        # The controller knows only its own model: gains and bounds scale with its masses.
        gamma = (ctl.AdaptiveCTC.gamma_scaled(m_nom, gamma=c["gamma"])
                 if c["gamma_mode"] == "scaled" else c["gamma"])
        actc = ctl.AdaptiveCTC(model, kp, kv, gamma, m_min=c["m_min_factor"] * m_nom,
                               m_max=c["m_max_factor"] * m_nom, sigma=c["sigma"], name="actc")
        d.add(actc)
        for s in ("q_d", "qd_d", "qdd_d"):
            d.connect(f"traj.{s}", f"actc.{s}")
        d.connect("plant.q", "actc.q")
        d.connect("plant.qd", "actc.qd")
        d.connect("plant.qdd", "actc.qdd")
        d.connect("actc.tau", tau_sink)
    elif kind == "slotine":
        m_nom = model.masses
        lam = _per_joint(c["lambda"], n, "[controller].lambda", where)
        kd = _per_joint(c["kd"] if c["kd"] is not None else kv, n, "[controller].kd", where)
        gamma = (ctl.AdaptiveCTC.gamma_scaled(m_nom, gamma=c["gamma"])
                 if c["gamma_mode"] == "scaled" else c["gamma"])
        sl = ctl.SlotineLi(model, lam, kd, gamma, m_min=c["m_min_factor"] * m_nom,
                           m_max=c["m_max_factor"] * m_nom, name="slotine")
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
    log = [f"{b}.{p}" for b, p in (("limit", "saturated"), ("actc", "m_hat"),
                                    ("slotine", "m_hat")) if b in d.blocks]
    context = {"robot": robot, "plant": plant, "model": model, "trajectory": traj,
               "fmu": str(fmu_path), "fmu_note": fmu_note, "q0": q0, "log": log,
               "torque_limits": None if limit is None else limit.limits.copy()}
    return d, context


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
