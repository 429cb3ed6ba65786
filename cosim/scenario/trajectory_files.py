"""Excitation trajectory files: the JSON coefficients of a Fourier-series trajectory.

`soacosim excitation --robot irb6620 --out FILE` (cosim/cli/excitation.py) runs
`controllers.optimise_excitation` and writes such a file; a scenario uses it with
`[trajectory] type = "excitation"`, `file = "..."` (a path relative to the scenario, or
the name of a file shipped in cosim/trajectories/, e.g. "irb6620_excitation"). The file
shipped for the IRB 6620 was written by the command in `SHIPPED_COMMAND`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

TRAJECTORY_DIR = Path(__file__).resolve().parent.parent / "trajectories"
FILE_KIND = "soacosim.excitation"
FILE_VERSION = 1
SHIPPED_COMMAND = ("soacosim excitation --robot irb6620 "
                   "--out cosim/trajectories/irb6620_excitation.json")
# the joint-sine preset's window for the comparison (its period: lcm of 4 s and 5 s)
SINES_WINDOW_S = 20.0
COMPARE_SAMPLES_PER_S = 10


def shipped() -> list[Path]:
    """The trajectory files that come with the package."""
    return sorted(TRAJECTORY_DIR.glob("*.json"))


def resolve(name: str, scenario: Path | None = None) -> Path:
    """The file a scenario's `[trajectory] file` names: relative to the scenario's folder
    (or the working directory), else a shipped file by name (with or without .json)."""
    p = Path(name)
    candidates = [scenario.parent / p if scenario is not None and not p.is_absolute() else p]
    if p.parent == Path("."):
        stem = p.name[:-5] if p.name.endswith(".json") else p.name
        candidates.append(TRAJECTORY_DIR / f"{stem}.json")
    for c in candidates:
        if c.is_file():
            return c
    names = ", ".join(f.stem for f in shipped()) or "none"
    raise ValueError(f"no excitation file {name!r} (relative to "
                     f"{'the scenario' if scenario is not None else 'the working directory'}"
                     f"; shipped: {names})")


def read(path: str | Path) -> dict[str, Any]:
    """A trajectory file's content, checked: its kind and the coefficient fields."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"excitation file {p}: cannot be read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"excitation file {p}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("kind") != FILE_KIND:
        raise ValueError(f"excitation file {p}: not a soacosim excitation file (its 'kind' "
                         f"must be {FILE_KIND!r}; write one with `soacosim excitation`)")
    missing = [k for k in ("a", "b", "omega_f", "q0", "dof") if k not in doc]
    if missing:
        raise ValueError(f"excitation file {p}: lacks the field(s) {', '.join(missing)}")
    return doc


def load_trajectory(path: str | Path, dof: int, *, name: str = "traj") -> Any:
    """The FourierTrajectory of a file, for a robot with `dof` joints."""
    from controllers import FourierTrajectory

    doc = read(path)
    if doc["dof"] != dof:
        raise ValueError(f"excitation file {path}: made for a robot with {doc['dof']} joints "
                         f"({doc.get('robot', '?')}), this robot has {dof}")
    try:
        return FourierTrajectory.from_dict(doc, name=name)
    except ValueError as exc:
        raise ValueError(f"excitation file {path}: {exc}") from None
