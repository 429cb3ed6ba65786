"""Where a robot came from, kept apart from its dynamics: `RobotSource`, the record a loader
leaves on the model it filled (a loader fills a model, it is not the model). `soacosim robot
info`, `fmu info`, the animation and a URDF round trip read it; no dynamics query does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

FramePlacement = tuple[int, np.ndarray, np.ndarray]  # body index (-1: base), rotation, origin


@dataclass(frozen=True, eq=False)  # eq=False: its frames hold arrays
class RobotSource:
    """The load report of one robot; every field is also a `Robot` attribute of that name.

    `frames`: every named frame, name -> (body index, -1 for the base; rotation; origin in
    that body's frame): the links of the loaded tree (moving bodies, the links merged into
    them, the base's links) and the flange, base to tip. `locked`: the source file's joints
    held fixed, by name, at the value they were merged at. `inertia_source`: per body where
    its inertia comes from ("given", "urdf", "repaired", "estimated (...)", or several
    joined by "+"). `inertia_repairs`: per URDF link whose inertia `repair_inertia=True`
    replaced, before, after, the problem and the distance (plant/inertia.py). `loaded`: how
    a URDF was read, {"urdf", "base", "tip", "lock", "warnings"}, empty otherwise.
    `provenance`: where the numbers come from, as the data file or the URDF says.

    `Robot` builds this record (it completes the frames with the bodies and the flange);
    treat it as read-only: `Robot`'s attributes of the same names return copies.
    """

    frames: dict[str, FramePlacement] = field(default_factory=dict)
    locked: dict[str, float] = field(default_factory=dict)
    inertia_source: list[str] = field(default_factory=list)
    inertia_repairs: dict[str, Any] = field(default_factory=dict)
    loaded: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def warnings(self) -> list[str]:
        """What the loader changed or could not use (a non-unit axis normalized, a repaired
        inertia, an estimated one, ...); empty for a robot not read from a URDF."""
        return list(self.loaded.get("warnings", []))

    @property
    def urdf(self) -> str | None:
        """The URDF file the robot was read from, or None."""
        return self.loaded.get("urdf")
