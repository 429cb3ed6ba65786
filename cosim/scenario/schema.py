"""Scenario files (TOML): robot, plant parameters, trajectory, controller, limits, master.

A scenario is checked field by field before anything runs; an error gives the field
path and the allowed values (the diagram built from it is scenario/build.py). See
docs/scenarios.md for every field.

Checking is the first stage of a run, and the only one: every later stage reads the checked
`Scenario`, whose fields all hold a value of their kind (defaults filled in).
"""

from __future__ import annotations

import copy
import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, a dependency there (pyproject)
    import tomli as tomllib


from ..results.result import parse_formats

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


class ScenarioError(ValueError):
    """A bad scenario field: the message starts with the file and the field path."""


_ANY_NUMBERS = "a number or a list of numbers"

# field -> (default, kind, allowed); kind: str | float | int | bool | vec | list | any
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
        # A URDF robot instead of the IRB 6620: Robot.from_urdf(urdf, tip=, lock=,
        # estimate_inertia=).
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
    # Optional blocks between the plant and the controller (controllers.JointSensors,
    # controllers.TorqueDrive): on when the section is given (`enabled` defaults to true
    # then), off otherwise, so a scenario without them runs the ideal loop unchanged.
    "sensors": {
        "enabled": (False, "bool", None),
        "resolution": (None, "vec", None),
        "counts_per_rev": (None, "vec", None),
        "gear_ratio": (None, "vec", None),
        "noise_std": (0.0, "vec", None),
        "velocity_noise_std": (0.0, "vec", None),
        "delay_steps": (1, "int", None),
        "velocity": ("difference", "str", ("difference", "filtered", "measured")),
        "cutoff_hz": (None, "float", None),
        "seed": (0, "int", None),
    },
    "drive": {
        "enabled": (False, "bool", None),
        "bandwidth_hz": (1000.0, "vec", None),
        "order": (1, "int", None),
        "damping": (0.7071067811865476, "float", None),
    },
    "master": {
        "step": (1e-3, "float", None),
        "duration": (10.0, "float", None),
        "log_every": (1, "int", None),
        "delay": (0, "int", None),
        "formats": (["parquet"], "any", None),  # result files: parquet, csv, mat
        "engine": ("auto", "str", ("auto", "native", "python")),  # cosim.Master's engine
        # cosim.Master's algorithm: the feedthrough order within a step, or every block on
        # the previous communication point's outputs (libcosim, fmpy.ssp)
        "algorithm": ("ordered", "str", ("ordered", "jacobi")),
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
    ("sensors", "cutoff_hz"): (lambda d: d["sensors"]["velocity"] == "filtered",
                               "[sensors].velocity is not 'filtered' (no velocity filter)"),
    ("drive", "damping"): (lambda d: d["drive"]["order"] == 2,
                           "[drive].order is 1 (a first-order lag has no damping)"),
}

OPTIONAL_SECTIONS = ("sensors", "drive")
"""Sections that add blocks to the loop when given (their `enabled` then defaults to true)."""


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

    def _given_copy(self) -> dict[str, Any]:
        """The given fields (those of checked data that differ from their defaults, for a
        Scenario made without them), to change and check again."""
        return copy.deepcopy(self.given if self.given is not None else _explicit(self.data))

    def with_changes(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some fields replaced, e.g. with_changes(controller={"type": "actc"}).
        A field set to None is removed (back to its default), e.g. when the new controller
        type does not use it: with_changes(controller={"type": "ctc", "gamma": None})."""
        raw = self._given_copy()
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

    def with_engine(self, engine: str) -> Scenario:
        """A copy that runs on another master engine (`[master] engine`). No other field's
        check reads the engine, so only its value is checked, not the whole scenario again:
        the copy equals `with_changes(master={"engine": engine})`."""
        value = _value(engine, SCHEMA["master"]["engine"], "[master].engine", _where(self.path))
        data = copy.deepcopy(self.data)
        data["master"]["engine"] = value
        given = self._given_copy()
        given.setdefault("master", {})["engine"] = value
        return Scenario(data, self.path, given)


def _explicit(data: dict[str, Any]) -> dict[str, Any]:
    """The fields of checked data that differ from their defaults (for a Scenario made
    without its `given` fields)."""
    out: dict[str, Any] = {k: data[k] for k in SCHEMA[""] if data[k] != SCHEMA[""][k][0]}
    for sec in (s for s in SCHEMA if s):
        fields = {k: v for k, v in data[sec].items() if v != SCHEMA[sec][k][0]}
        if fields or sec not in OPTIONAL_SECTIONS:  # an optional section given turns it on
            out[sec] = fields
    return out


def recheck(data: dict[str, Any], path: Path | None = None) -> Scenario:
    """Check a scenario's full data again (e.g. `metadata.json`'s `scenario`, every default
    filled in): only the fields that differ from their defaults count as given."""
    return check(_explicit(data), path)


def _where(path: Path | None) -> str:
    return f"scenario {path.name}" if path else "scenario"


def check(raw: dict[str, Any], path: Path | None = None) -> Scenario:
    """Validate a parsed scenario, filling defaults; ScenarioError names the field.

    The checks run in this order, each a function of its own: the fields and their kinds
    (`_fill`), then each section's ranges, then the cross-field rules (steps, fields the
    chosen parts leave unused), last the FMU file."""
    where = _where(path)
    data = _fill(raw, path, where)
    _check_master(data["master"], where)
    _check_mass_factors(data, where)
    _check_plant(data["plant"], where)
    _check_trajectory(data["trajectory"], path, where)
    _check_controller(data["controller"], where)
    _check_robot(data["robot"], where)
    _check_limits(data["limits"], where)
    _check_start(data["plant"], where)
    _check_effects(data, raw, where)
    _check_steps(data, where)
    _check_used(data, raw, where)
    _check_fmu_file(data["plant"], path, where)
    return Scenario(data, path, copy.deepcopy(raw))


def _unknown(key: str, allowed: list[str], field: str, where: str) -> ScenarioError:
    """An unknown field's error: the nearest allowed name, and all of them."""
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ScenarioError(f"{where}: unknown field {field}{hint}; allowed: {', '.join(allowed)}")


def _fill(raw: dict[str, Any], path: Path | None, where: str) -> dict[str, Any]:
    """Every field of the schema, from `raw` or its default, of its kind; an unknown field
    or section is an error with the nearest allowed name."""
    data: dict[str, Any] = {}
    sections = [s for s in SCHEMA if s]
    for key in raw:
        if key not in SCHEMA[""] and key not in sections:
            raise _unknown(key, list(SCHEMA[""]) + sections, repr(key), where)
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
                raise _unknown(key, list(SCHEMA[sec]), f"[{sec}].{key}", where)
        data[sec] = {key: _value(given.get(key, spec[0]), spec, f"[{sec}].{key}", where)
                     for key, spec in SCHEMA[sec].items()}
    return data


def _check_master(m: dict[str, Any], where: str) -> None:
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


def _check_mass_factors(data: dict[str, Any], where: str) -> None:
    for sec, key in (("plant", "mass_factor"), ("controller", "mass_factor")):
        if data[sec][key] <= 0:
            raise ScenarioError(f"{where}: [{sec}].{key} must be > 0, got {data[sec][key]}")


def _check_plant(p: dict[str, Any], where: str) -> None:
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


def _check_trajectory(tr: dict[str, Any], path: Path | None, where: str) -> None:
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


def _check_controller(c: dict[str, Any], where: str) -> None:
    """Gains > 0, and the combinations of type, adaptation, estimate and gamma that exist."""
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


def _check_robot(r: dict[str, Any], where: str) -> None:
    if r["model"] == "urdf" and not r["urdf"]:
        raise ScenarioError(f"{where}: [robot].model = 'urdf' needs [robot].urdf = 'file.urdf'")


def _check_limits(limits: dict[str, Any], where: str) -> None:
    lim = limits["torque"]
    if not isinstance(lim, bool | list):
        raise ScenarioError(f"{where}: [limits].torque must be true, false or a list of "
                            f"numbers, got {lim!r}")
    if isinstance(lim, list):
        limits["torque"] = _value(lim, (None, "list", None), "[limits].torque", where)
        if np.any(np.asarray(limits["torque"]) <= 0):
            raise ScenarioError(f"{where}: [limits].torque must be > 0, got {lim}")


def _check_effects(data: dict[str, Any], raw: dict[str, Any], where: str) -> None:
    """`[sensors]` and `[drive]`: on when given; their values in range (the blocks' own
    checks, reported against the scenario's fields)."""
    for sec in OPTIONAL_SECTIONS:
        if sec in raw and "enabled" not in raw[sec]:
            data[sec]["enabled"] = True
    s, dr = data["sensors"], data["drive"]
    if s["resolution"] is not None and (s["counts_per_rev"] is not None
                                        or s["gear_ratio"] is not None):
        raise ScenarioError(f"{where}: give [sensors].resolution (rad per count at the joint) "
                            f"or [sensors].counts_per_rev and gear_ratio, not both")
    for key in ("counts_per_rev", "gear_ratio", "cutoff_hz"):
        if s[key] is not None and np.any(np.asarray(s[key], dtype=float) <= 0):
            raise ScenarioError(f"{where}: [sensors].{key} must be > 0, got {s[key]}")
    for key in ("resolution", "noise_std", "velocity_noise_std"):
        if s[key] is not None and np.any(np.asarray(s[key], dtype=float) < 0):
            raise ScenarioError(f"{where}: [sensors].{key} must be >= 0, got {s[key]}")
    if s["delay_steps"] < 0 or s["seed"] < 0:
        key = "delay_steps" if s["delay_steps"] < 0 else "seed"
        raise ScenarioError(f"{where}: [sensors].{key} must be >= 0, got {s[key]}")
    if s["velocity"] == "filtered" and s["cutoff_hz"] is None:
        raise ScenarioError(f"{where}: [sensors].velocity = 'filtered' needs "
                            f"[sensors].cutoff_hz (the low-pass's corner in Hz, e.g. 100)")
    if dr["order"] not in (1, 2):
        raise ScenarioError(f"{where}: [drive].order must be 1 or 2, got {dr['order']}")
    if np.any(np.asarray(dr["bandwidth_hz"], dtype=float) <= 0) or dr["damping"] <= 0:
        key = "damping" if dr["damping"] <= 0 else "bandwidth_hz"
        raise ScenarioError(f"{where}: [drive].{key} must be > 0, got {dr[key]}")


def _check_start(p: dict[str, Any], where: str) -> None:
    start = p["start"]
    if not (start == "trajectory" or isinstance(start, list)):
        raise ScenarioError(f"{where}: [plant].start must be 'trajectory' or a list of joint "
                            f"positions, got {start!r}")
    if isinstance(start, list):
        p["start"] = _value(start, (None, "list", None), "[plant].start", where)


def _check_fmu_file(p: dict[str, Any], path: Path | None, where: str) -> None:
    """A `[plant] fmu` other than the default must be a readable FMU, before anything runs."""
    if p["fmu"] != "default":
        from fmu.description import readable_fmu

        try:
            readable_fmu(_relative_to(path, p["fmu"]), "[plant].fmu =")
        except ValueError as exc:
            raise ScenarioError(f"{where}: {exc}") from None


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
        from .trajectory_files import read, resolve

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
    if kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: {field} must be true or false, got {value!r}")
        return value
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
