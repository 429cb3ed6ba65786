"""Scenario files (TOML): robot, plant parameters, trajectory, controller, limits, master.

A scenario is checked field by field before anything runs; an error gives the field
path and the allowed values. `build_diagram` turns it into a diagram of the plant FMU
and the controller blocks, wired as in thesis Fig. 4.1 (CTC) and Fig. 6.13 (ACTC).
See docs/scenarios.md for every field.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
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
from .result import parse_formats

SCENARIO_DIR = Path(__file__).with_name("scenarios")


class ScenarioError(ValueError):
    """A bad scenario field: the message starts with the file and the field path."""


_ANY_NUMBERS = "a number or a list of numbers"

# field -> (default, kind, allowed); kind: str | float | int | bool | vec | any
SCHEMA: dict[str, dict[str, tuple[Any, str, tuple[Any, ...] | None]]] = {
    "": {
        "name": ("", "str", None),
        "description": ("", "str", None),
        "study": ("custom", "str", ("joint", "operational", "payload", "custom", "excitation")),
    },
    "robot": {
        "model": ("irb6620", "str", ("irb6620", "urdf")),
        "urdf": ("", "str", None),
    },
    "plant": {
        "mass_factor": (1.0, "float", None),
        "link_mass_factor": (1.0, "vec", None),
        "fmu": ("default", "str", None),
        "payload_mass": (0.0, "float", None),
        "payload_com": ([0.0, 0.0, 0.0], "vec", None),
        "payload_inertia": (None, "vec", None),
        "viscous": (0.0, "vec", None),
        "coulomb": (0.0, "vec", None),
        "h_internal": (0.0, "float", None),
        "start": ("trajectory", "any", None),
        "start_offset": (0.0, "vec", None),
        # A URDF robot (issue 10): Robot.from_urdf(urdf, tip=, lock=, estimate_inertia=).
        "urdf": ("", "str", None),
        "tip": ("", "str", None),
        "lock": ({}, "any", None),
        "estimate_inertia": ({}, "any", None),
    },
    "trajectory": {
        "type": ("sines", "str", ("sines", "ellipse", "quintic", "fourier", "excitation")),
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
        # Fourier series (controllers.FourierTrajectory), explicit or from a file that
        # `soacosim excitation` wrote (cosim/excitation.py)
        "a": (None, "list", None),
        "b": (None, "list", None),
        "omega_f": (None, "float", None),
        "q0": (None, "vec", None),
        "file": ("irb6620_excitation", "str", None),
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
        "adaptation": ("gradient", "str", ("gradient", "composite")),
        "estimate": ("masses", "str", ("masses", "payload", "inertial")),
        "forgetting": (0.1, "float", None),
        "ls_prior": (1000.0, "float", None),
        "lambda": (10.0, "vec", None),
        "kd": (None, "vec", None),
        "kd_inertia": (20.0, "float", None),
        "sample_time": (None, "float", None),
    },
    "limits": {
        "torque": (True, "any", None),
    },
    "master": {
        "step": (1e-3, "float", None),
        "duration": (10.0, "float", None),
        "log_every": (1, "int", None),
        "delay": (0, "int", None),
        "formats": (["parquet"], "any", None),  # result files: parquet, csv, mat
        "engine": ("auto", "str", ("auto", "native", "python")),  # cosim.Master's engine
    },
}


# Which fields each choice of a section uses: section -> (the field that chooses, {choice:
# the other fields of the section it reads}). A field given explicitly in a scenario that the
# chosen row does not list is an error naming the field and the choice; defaults do not count.
# Every field of such a section appears in at least one row (tests/test_cosim_scenario.py
# checks it), so a new field needs its entries here.
USED_BY: dict[str, tuple[str, dict[str, frozenset[str]]]] = {
    "robot": ("model", {
        "irb6620": frozenset(),
        "urdf": frozenset({"urdf"}),
    }),
    "trajectory": ("type", {
        "sines": frozenset({"preset", "amplitude", "frequency_hz", "phase", "offset"}),
        "ellipse": frozenset({"preset", "centre", "semi_axes", "normal", "period"}),
        "quintic": frozenset({"times", "waypoints"}),
        "fourier": frozenset({"a", "b", "omega_f", "q0"}),
        "excitation": frozenset({"file"}),
    }),
    "controller": ("type", {
        "ctc": frozenset({"mass_factor", "kp", "kv"}),
        "pd": frozenset({"mass_factor", "kp", "kv"}),
        "actc": frozenset({"mass_factor", "kp", "kv", "gamma", "gamma_mode", "m_min_factor",
                           "m_max_factor", "sigma", "sample_time", "adaptation",
                           "estimate", "forgetting", "ls_prior"}),
        "slotine": frozenset({"mass_factor", "lambda", "kd", "kd_inertia", "gamma",
                              "gamma_mode", "m_min_factor", "m_max_factor", "sigma",
                              "sample_time", "estimate", "adaptation", "forgetting",
                              "ls_prior"}),
    }),
}

# Fields read only when another field has a certain value: (section, field) -> (the test on
# the checked data, what makes the field unused).
USED_IF: dict[tuple[str, str], tuple[Any, str]] = {
    ("plant", "payload_com"): (lambda d: d["plant"]["payload_mass"] > 0,
                               "[plant].payload_mass is 0 (no payload)"),
    ("plant", "payload_inertia"): (lambda d: d["plant"]["payload_mass"] > 0,
                                   "[plant].payload_mass is 0 (no payload)"),
    # estimate = "inertial" keeps every pseudo-inertia > 0 instead of bounding the masses
    **{("controller", key): (lambda d: d["controller"]["estimate"] != "inertial",
                             "[controller].estimate is 'inertial' (physical consistency "
                             "replaces the mass bounds and the leak)")
       for key in ("m_min_factor", "m_max_factor", "sigma")},
}


def _check_used(data: dict[str, Any], given: dict[str, Any], where: str) -> None:
    """Refuse an explicitly given field that the chosen controller, trajectory or robot (or
    the value of another field) leaves unused."""
    for sec, (selector, rows) in USED_BY.items():
        choice = data[sec][selector]
        uses = rows[choice]
        for key in given.get(sec, {}):
            if key != selector and key not in uses:
                part = {"controller": "controller type", "trajectory": "trajectory type",
                        "robot": "robot model"}[sec]
                raise ScenarioError(
                    f"{where}: [{sec}].{key} is not used by {part} {choice!r} "
                    f"([{sec}].{selector}); remove it. {part.capitalize()} {choice!r} uses: "
                    f"{', '.join(sorted(uses)) or 'no other field'}")
    for (sec, key), (test, reason) in USED_IF.items():
        if key in given.get(sec, {}) and not test(data):
            raise ScenarioError(f"{where}: [{sec}].{key} is not used: {reason}; remove it")


@dataclass
class Scenario:
    """A checked scenario: `data[section][field]` with every default filled in; `given`
    holds only the fields the file (or caller) set explicitly."""

    data: dict[str, Any]
    path: Path | None = None
    given: dict[str, Any] | None = None

    @property
    def name(self) -> str:
        return self.data["name"]

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.data[section]

    def with_changes(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some fields replaced, e.g. with_changes(controller={"type": "actc"}).
        A field set to None is removed (back to its default), e.g. when the new controller
        type does not use it: with_changes(controller={"type": "ctc", "gamma": None})."""
        raw = copy.deepcopy(self.given if self.given is not None else _explicit(self.data))
        for sec, fields in sections.items():
            if sec in ("name", "description", "study"):
                raw[sec] = fields
            elif not isinstance(fields, dict):
                raise ScenarioError(f"with_changes: [{sec}] takes a dict of fields, got "
                                    f"{fields!r}")
            else:
                target = raw.setdefault(sec, {})
                for key, value in fields.items():
                    if value is None:
                        target.pop(key, None)
                    else:
                        target[key] = value
        return check(raw, self.path)


def _explicit(data: dict[str, Any]) -> dict[str, Any]:
    """The fields of checked data that differ from their defaults (for a Scenario made
    without its `given` fields)."""
    out: dict[str, Any] = {k: data[k] for k in SCHEMA[""] if data[k] != SCHEMA[""][k][0]}
    for sec in (s for s in SCHEMA if s):
        out[sec] = {k: v for k, v in data[sec].items() if v != SCHEMA[sec][k][0]}
    return out


def recheck(data: dict[str, Any], path: Path | None = None) -> Scenario:
    """Check a scenario's full data again (e.g. `metadata.json`'s `scenario`, every default
    filled in): only the fields that differ from their defaults count as given."""
    return check(_explicit(data), path)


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
    if m["delay"] < 0:
        raise ScenarioError(f"{where}: [master].delay (samples of computational delay of the "
                            f"controller's torque) must be >= 0, got {m['delay']}")
    if m["log_every"] < 1:
        raise ScenarioError(f"{where}: [master].log_every must be >= 1, got {m['log_every']}")
    try:
        m["formats"] = list(parse_formats(m["formats"], "[master].formats"))
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    for sec, key in (("plant", "mass_factor"), ("controller", "mass_factor")):
        if data[sec][key] <= 0:
            raise ScenarioError(f"{where}: [{sec}].{key} must be > 0, got {data[sec][key]}")
    p = data["plant"]
    for key in ("payload_mass", "h_internal"):
        if p[key] < 0:
            raise ScenarioError(f"{where}: [plant].{key} must be >= 0 (0 = none / the FMU's "
                                f"default), got {p[key]}")
    if np.any(np.asarray(p["link_mass_factor"]) <= 0):
        raise ScenarioError(f"{where}: [plant].link_mass_factor must be > 0, got "
                            f"{p['link_mass_factor']}")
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
    _check_fourier(tr, path, where)
    c = data["controller"]
    for key in ("kp", "kv", "lambda", "kd"):
        if c[key] is not None and np.any(np.asarray(c[key]) <= 0):
            raise ScenarioError(f"{where}: [controller].{key} must be > 0, got {c[key]}")
    if c["gamma"] < 0 or (c["gamma"] == 0 and c["adaptation"] != "composite"):
        raise ScenarioError(f"{where}: [controller].gamma must be > 0 (or 0 with adaptation = "
                            f"'composite': no gradient term), got {c['gamma']}")
    if c["estimate"] == "payload" and c["type"] != "actc":
        raise ScenarioError(f"{where}: [controller].estimate = 'payload' needs type = 'actc', "
                            f"got {c['type']!r}")
    if c["type"] == "slotine" and c["adaptation"] == "composite" and c["estimate"] != "inertial":
        raise ScenarioError(f"{where}: [controller].adaptation = 'composite' with type = "
                            f"'slotine' needs estimate = 'inertial' (the masses-only "
                            f"Slotine-Li is a gradient law)")
    if c["estimate"] == "inertial" and c["adaptation"] == "composite" and c["gamma"] != 0:
        raise ScenarioError(f"{where}: [controller].estimate = 'inertial' with adaptation = "
                            f"'composite' needs gamma = 0 (least squares alone), got "
                            f"{c['gamma']}")
    for key in ("forgetting", "ls_prior", "kd_inertia"):
        if c[key] < 0 or (key != "forgetting" and c[key] == 0):
            raise ScenarioError(f"{where}: [controller].{key} must be "
                                f"{'>= 0' if key == 'forgetting' else '> 0'}, got {c[key]}")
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
    _check_steps(data, where)
    _check_used(data, raw, where)
    if data["plant"]["fmu"] != "default":
        from fmu.description import readable_fmu

        try:
            readable_fmu(_relative_to(path, data["plant"]["fmu"]), "[plant].fmu =")
        except ValueError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
    return Scenario(data, path, copy.deepcopy(raw))


def _check_fourier(tr: dict[str, Any], path: Path | None, where: str) -> None:
    """[trajectory] type 'fourier' needs a, b, omega_f > 0; type 'excitation' a file that
    exists and is an excitation file (checked before anything runs)."""
    if tr["type"] == "fourier":
        for key in ("a", "b", "omega_f"):
            if tr[key] is None:
                raise ScenarioError(f"{where}: [trajectory].{key} is required with type "
                                    "'fourier'")
        if tr["omega_f"] <= 0:
            raise ScenarioError(f"{where}: [trajectory].omega_f must be > 0 [rad/s], got "
                                f"{tr['omega_f']}")
    elif tr["type"] == "excitation":
        from .excitation import read, resolve

        try:
            read(resolve(tr["file"], path))
        except ValueError as exc:
            raise ScenarioError(f"{where}: [trajectory].file: {exc}") from None


def _relative_to(scenario: Path | None, name: str) -> Path:
    """A file named in a scenario: relative paths are relative to the scenario's folder."""
    p = Path(name)
    return scenario.parent / p if scenario is not None and not p.is_absolute() else p


def _whole_multiple(value: float, step: float) -> bool:
    ratio = value / step
    return round(ratio) >= 1 and abs(round(ratio) * step - value) <= 1e-9 * value


def _check_steps(data: dict[str, Any], where: str) -> None:
    """The master runs a whole number of base steps, and a block's sample time is a whole
    number of them; the adaptive blocks default to the master step."""
    m = data["master"]
    if not _whole_multiple(m["duration"], m["step"]):
        raise ScenarioError(f"{where}: [master].duration = {m['duration']} s is not a whole "
                            f"number of [master].step = {m['step']} s")
    ts = data["controller"]["sample_time"]
    if ts is not None and (ts <= 0 or not _whole_multiple(ts, m["step"])):
        raise ScenarioError(f"{where}: [controller].sample_time = {ts} s must be a whole "
                            f"multiple (>= 1) of [master].step = {m['step']} s; leave it "
                            "out to update at every master step")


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
    if not p.is_file():
        raise ScenarioError(f"scenario {path}: is a directory, not a TOML file")
    if tomllib is None:  # pragma: no cover
        raise ScenarioError("reading TOML on Python 3.10 needs the 'tomli' package")
    try:
        raw = tomllib.loads(p.read_text())
    except UnicodeDecodeError:
        raise ScenarioError(f"{_where(p)}: not a text (TOML) file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{_where(p)}: not valid TOML: {exc}") from None
    return check(raw, p)


def shipped() -> list[Path]:
    """The scenario files that come with the package."""
    return sorted(SCENARIO_DIR.glob("*.toml"))


# ---------------------------------------------------------------------- building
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
            from .excitation import load_trajectory, resolve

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
        from .blocks import UnitDelay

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
