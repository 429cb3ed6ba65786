"""What a viewer draws of a robot, kept apart from its dynamics (Pinocchio's GeometryModel
beside its Model): `Visual`, one URDF `<visual>` placed on a body, and `VisualModel`, all of
a robot's visuals. The dynamics never look at either.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

VISUAL_GEOMETRIES = ("mesh", "box", "cylinder", "sphere")


@dataclass(frozen=True, eq=False)
class Visual:
    """One `<visual>` of a URDF link, placed on the body it moves with (what a viewer draws;
    the dynamics never look at it).

    `body` is the body index (-1: the base, fixed to the world); `transform` (4, 4) places
    the geometry's frame in that body's frame (the link's pose in the body, through fixed
    and locked joints, times the visual's `<origin>`). `size` is per `geometry`: box
    (x, y, z), cylinder (radius, length) along its z axis, sphere (radius,), mesh its scale
    (sx, sy, sz). A mesh keeps `filename` as written and `path`, the file it resolved to
    (plant reads no mesh); `path` is None when it could not be found, and `problem` says
    why (a visual that cannot be drawn at all, e.g. an unknown geometry, has `problem`
    too). `rgba` (0..1) is the URDF `<material>` colour, inline or by name, when given."""

    body: int
    link: str
    geometry: str
    transform: np.ndarray
    size: tuple[float, ...]
    filename: str = ""
    path: str | None = None
    rgba: tuple[float, float, float, float] | None = None
    material: str | None = None
    problem: str | None = None

    @property
    def drawable(self) -> bool:
        return self.problem is None


def _check_body(visual: Visual, dof: int) -> None:
    if not -1 <= visual.body < dof:
        raise ValueError(f"visual of link '{visual.link}': body index {visual.body} is not in "
                         f"[-1, {dof - 1}]")


class VisualModel:
    """Every visual of a robot's links (the moving bodies, the links merged into them, the
    base's links), base to tip, and the folders `package://` mesh names were looked up in.

    Immutable; a robot made from another (`scaled`, `with_payload`, ...) shares it, since
    none of those moves a body.
    """

    def __init__(self, visuals: Iterable[Visual] | None = None, dof: int | None = None,
                 package_dirs: Any = None) -> None:
        visuals = tuple(visuals or ())
        for v in visuals:
            if not isinstance(v, Visual):
                raise ValueError(f"visuals must be plant.robot.Visual entries, got {v!r}")
            if dof is not None:
                _check_body(v, dof)
        self._visuals = visuals
        dirs = ([package_dirs] if isinstance(package_dirs, str | os.PathLike)
                else list(package_dirs or []))
        self._package_dirs = tuple(str(d) for d in dirs)

    def check_bodies(self, dof: int) -> None:
        """Raise ValueError unless every visual sits on the base or one of `dof` bodies."""
        for v in self._visuals:
            _check_body(v, dof)

    @property
    def visuals(self) -> tuple[Visual, ...]:
        """The visuals, base to tip (`Robot.visuals` is this tuple)."""
        return self._visuals

    @property
    def package_dirs(self) -> tuple[str, ...]:
        """The `package_dirs` the URDF's mesh names were resolved through (empty when none
        were given or the robot was not read from a URDF)."""
        return self._package_dirs

    def of_body(self, body: int) -> tuple[Visual, ...]:
        """The visuals that move with body `body` (-1: the base)."""
        return tuple(v for v in self._visuals if v.body == body)

    def of_link(self, link: str) -> tuple[Visual, ...]:
        """The visuals of the URDF link named `link`."""
        return tuple(v for v in self._visuals if v.link == link)

    def __len__(self) -> int:
        return len(self._visuals)

    def __iter__(self) -> Iterator[Visual]:
        return iter(self._visuals)

    def __repr__(self) -> str:
        return f"VisualModel({len(self._visuals)} visuals)"
