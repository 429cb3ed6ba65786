"""The robot model: an immutable serial-chain description and its SOA dynamics.

`Robot` is the Model of the Model/Data split seen from Python: its parameters never
change after construction (`scaled`, `with_masses`, `with_payload` return new robots),
and each query is one call into the C++ core (plant/cpp/soa.cpp), which owns the
preallocated workspace. What a viewer draws (`Robot.visual_model`, plant/visuals.py) and
where the robot came from (`Robot.source`, plant/source.py) are objects of their own; the
dynamics read neither. The URDF loader (plant/urdf.py) builds Robots: this module does not
know it.

Conventions (thesis chapter 3): spatial vectors are [angular; linear] in base (world)
axes; the Jacobian maps qd to the flange twist [omega; v_flange_origin]; `f_tip` is
the wrench the flange exerts on its environment, [torque about the flange origin;
force], in world axes (eq. 3.42: tau = M qdd + C + J^T F_t).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from . import _soa
from .inertia import check_link_inertia
from .source import FramePlacement, RobotSource
from .spatial import rotation_rpy, rpy_from_rotation
from .visuals import VISUAL_GEOMETRIES, Visual, VisualModel

# Visual and the rotation helpers lived here first; code that imports them from here still can.
__all__ = [
    "PRISMATIC", "REVOLUTE", "VISUAL_GEOMETRIES", "JointLimits", "Payload", "Robot",
    "RobotSource", "Visual", "VisualModel", "check_inertia", "rotation_rpy",
    "rpy_from_rotation",
]

REVOLUTE, PRISMATIC = "revolute", "prismatic"


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits: position (n, 2) [lower, upper], velocity (n,), torque (n,)."""

    position: np.ndarray
    velocity: np.ndarray
    torque: np.ndarray


@dataclass(frozen=True)
class Payload:
    """A rigid load on the flange: mass, CoM and inertia about the CoM in flange axes."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray


def _array(
    value: Any,
    shape: tuple[int, ...],
    what: str,
    names: list[str] | None = None,
    allow_inf: bool = False,
) -> np.ndarray:
    """`value` as a float array of `shape`; with `names` (one label per leading row, e.g.
    "link 'arm'"), a non-finite entry is reported by the label of its row."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not a numeric array ({exc})") from None
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if np.any(bad):
        if names is not None and arr.ndim >= 1:
            k = int(np.argwhere(bad)[0][0])
            raise ValueError(f"{names[k]}: {what} is not finite: {arr[k].tolist()}")
        raise ValueError(f"{what} is not finite: {arr.tolist()}")
    return arr


def _per_joint(value: Any, n: int, what: str, default: float, joints: list[str],
               allow_inf: bool = False) -> np.ndarray:
    """`value` as one float per joint: None is `default` for every joint, a scalar is that
    value for every joint."""
    if value is None:
        return np.full(n, default)
    if np.ndim(value) == 0:  # one value for every joint
        value = np.full(n, value, dtype=object)
    return _array(value, (n,), what, joints, allow_inf)


def check_inertia(mass: float, inertia: np.ndarray, what: str) -> None:
    """Raise ValueError unless (mass, inertia about the CoM) is physically consistent:
    positive semi-definite and the triangle inequality (plant/inertia.py); a point mass
    (zero inertia) is."""
    problem = check_link_inertia(mass, inertia)
    if problem is not None:
        raise ValueError(f"{what}: {problem}")


def _joint_limits(position: Any, velocity: Any, torque: Any, joint_names: list[str]
                  ) -> JointLimits:
    """Checked, read-only limits; None (or an infinite entry) means no limit."""
    n = len(joint_names)
    joints = [f"joint '{name}'" for name in joint_names]
    if position is None:
        position = np.tile([-np.inf, np.inf], (n, 1))
    pos = np.array(position, dtype=float)
    if pos.shape != (n, 2) or np.any(np.isnan(pos)):
        raise ValueError(f"position_limits must have shape ({n}, 2) without NaN")
    for k in range(n):
        if pos[k, 0] > pos[k, 1]:
            raise ValueError(
                f"joint '{joint_names[k]}': lower position limit {pos[k, 0]} "
                f"is above the upper {pos[k, 1]}"
            )
    vel = _per_joint(velocity, n, "velocity_limits", np.inf, joints, allow_inf=True)
    tor = _per_joint(torque, n, "torque_limits", np.inf, joints, allow_inf=True)
    for what, arr in (("velocity_limits", vel), ("torque_limits", tor)):
        bad = np.flatnonzero(~(arr > 0.0))
        if bad.size:
            raise ValueError(
                f"joint '{joint_names[bad[0]]}': {what} must be > 0 (inf for none), "
                f"got {arr[bad[0]]}"
            )
    for arr in (pos, vel, tor):
        arr.setflags(write=False)
    return JointLimits(pos, vel, tor)


def _source_record(link_names: list[str], tip_name: str, tip_frame: FramePlacement, *,
                   frames: dict[str, Any] | None, locked: dict[str, float] | None,
                   inertia_source: list[str] | None, inertia_repairs: dict[str, Any] | None,
                   loaded: dict[str, Any] | None, provenance: dict[str, Any] | None
                   ) -> RobotSource:
    """The load report checked against the model, its frames completed: every body is a
    frame of its link's name (unless the source placed one) and the flange is `tip_name`."""
    n = len(link_names)
    provenance = dict(provenance or {})
    placed: dict[str, FramePlacement] = {}
    for fname, (k, R, p) in (frames or {}).items():
        k = int(k)
        if not -1 <= k < n:
            raise ValueError(f"frame '{fname}': body index {k} is not in [-1, {n - 1}]")
        placed[str(fname)] = (k, _array(R, (3, 3), f"frame '{fname}' rotation"),
                              _array(p, (3,), f"frame '{fname}' origin"))
    for k, lname in enumerate(link_names):
        placed.setdefault(lname, (k, np.eye(3), np.zeros(3)))
    placed[tip_name] = tip_frame
    locked = {str(k): float(v) for k, v in (locked or {}).items()}
    if inertia_source is None:
        inertia_source = ["given"] * n
    if len(inertia_source) != n:
        raise ValueError(f"inertia_source needs {n} entries, got {len(inertia_source)}")
    return RobotSource(frames=placed, locked=locked,
                       inertia_source=[str(x) for x in inertia_source],
                       inertia_repairs=dict(inertia_repairs or {}), loaded=dict(loaded or {}),
                       provenance=provenance)


class Robot:
    """A serial chain of revolute and prismatic joints with SOA dynamics.

    Build one with `Robot.irb6620()`, `Robot.from_urdf(path)` or the constructor.
    All arrays are per joint/link, base to tip; frames: joint k's frame is placed in
    body k-1's frame by (`joint_rotation[k]`, `joint_origin[k]`), and body k's frame is
    the joint frame moved by q_k about/along `axis[k]`.

    A robot holds three things: the dynamic model and its limits (the constructor's
    keywords up to `torque_limits`, and `tip_name`); `visual_model`, what a viewer draws
    (`visuals=`); and `source`, where it came from (`provenance=`, `frames=`, `locked=`,
    `inertia_source=`, `inertia_repairs=`, `loaded=`), each field also an attribute of
    the robot.
    """

    # Set by plant/__init__.py from plant/urdf.py, so that the loader depends on the model
    # and not the other way round (the package imports both, then joins them).
    from_urdf: ClassVar[Callable[..., Robot]]
    to_urdf: Callable[[Robot, str | Path], Path]

    def __init__(
        self,
        *,
        name: str,
        link_names: list[str],
        joint_names: list[str],
        joint_types: list[str],
        joint_origin: Any,
        joint_rotation: Any,
        axis: Any,
        mass: Any,
        com: Any,
        inertia: Any,
        tip_origin: Any = (0.0, 0.0, 0.0),
        tip_rotation: Any = None,
        gravity: Any = (0.0, 0.0, -9.81),
        payload: Payload | None = None,
        viscous: Any = None,
        coulomb: Any = None,
        armature: Any = None,
        position_limits: Any = None,
        velocity_limits: Any = None,
        torque_limits: Any = None,
        provenance: dict[str, Any] | None = None,
        tip_name: str = "flange",
        frames: dict[str, tuple[int, Any, Any]] | None = None,
        locked: dict[str, float] | None = None,
        inertia_source: list[str] | None = None,
        inertia_repairs: dict[str, Any] | None = None,
        loaded: dict[str, Any] | None = None,
        visuals: Any = None,
    ) -> None:
        """Check every parameter (ValueError naming the joint or link at fault) and build the
        C++ core. `visuals` is a sequence of `Visual`, or a `VisualModel`."""
        self.name = name
        self._set_joints(link_names, joint_names, joint_types)
        self._set_kinematics(joint_origin, joint_rotation, axis)
        self._set_links(mass, com, inertia)
        self._set_tip(tip_origin, tip_rotation)
        self._gravity = _array(gravity, (3,), "gravity")
        self._set_payload(payload)
        self._set_joint_dynamics(viscous, coulomb, armature)
        self._limits = _joint_limits(position_limits, velocity_limits, torque_limits,
                                     self._joint_names)
        self._tip_name = str(tip_name)
        self._source = _source_record(
            self._link_names, self._tip_name,
            (self.dof - 1, self._tip_rotation.copy(), self._tip_origin.copy()),
            frames=frames, locked=locked, inertia_source=inertia_source,
            inertia_repairs=inertia_repairs, loaded=loaded, provenance=provenance)
        if isinstance(visuals, VisualModel):  # shared: it is immutable
            visuals.check_bodies(self.dof)
            self._visual_model = visuals
        else:
            self._visual_model = VisualModel(visuals, self.dof)
        self._core = _soa.Core(self.description(), self._link_names)
        self._unit_scale = np.ones(len(self.mass_parameters))

    # ------------------------------------------------------------------ checking
    # The constructor's steps, in the order it checks (the first error is the one reported).
    def _set_joints(self, link_names: list[str], joint_names: list[str],
                    joint_types: list[str]) -> None:
        n = len(joint_types)
        if n < 1:
            raise ValueError("a robot needs at least one joint")
        if len(link_names) != n or len(joint_names) != n:
            raise ValueError(
                f"link_names ({len(link_names)}) and joint_names ({len(joint_names)}) "
                f"must each have {n} entries, one per joint"
            )
        for k, t in enumerate(joint_types):
            if t not in (REVOLUTE, PRISMATIC):
                raise ValueError(
                    f"joint '{joint_names[k]}': type must be 'revolute' or 'prismatic', got {t!r}"
                )
        self._link_names = list(link_names)
        self._joint_names = list(joint_names)
        self._joint_types = list(joint_types)
        self._joint_labels = [f"joint '{name}'" for name in joint_names]
        self._link_labels = [f"link '{name}'" for name in link_names]

    def _set_kinematics(self, joint_origin: Any, joint_rotation: Any, axis: Any) -> None:
        n, joints = self.dof, self._joint_labels
        self._joint_origin = _array(joint_origin, (n, 3), "joint_origin", joints)
        self._joint_rotation = _array(joint_rotation, (n, 3, 3), "joint_rotation", joints)
        axis = _array(axis, (n, 3), "axis", joints)
        norms = np.linalg.norm(axis, axis=1)
        for k in range(n):
            if norms[k] < 1e-12:
                raise ValueError(f"joint '{self._joint_names[k]}': axis has zero length")
            R = self._joint_rotation[k]
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
                raise ValueError(
                    f"joint '{self._joint_names[k]}': joint_rotation is not a rotation")
        self._axis = axis / norms[:, None]

    def _set_links(self, mass: Any, com: Any, inertia: Any) -> None:
        n, links = self.dof, self._link_labels
        self._mass = _array(mass, (n,), "mass", links)
        self._com = _array(com, (n, 3), "com", links)
        self._inertia = _array(inertia, (n, 3, 3), "inertia", links)
        for k in range(n):
            check_inertia(self._mass[k], self._inertia[k], links[k])

    def _set_tip(self, tip_origin: Any, tip_rotation: Any) -> None:
        self._tip_origin = _array(tip_origin, (3,), "tip_origin")
        self._tip_rotation = (
            np.eye(3) if tip_rotation is None else _array(tip_rotation, (3, 3), "tip_rotation")
        )
        if not np.allclose(self._tip_rotation @ self._tip_rotation.T, np.eye(3), atol=1e-9):
            raise ValueError("tip_rotation is not a rotation")

    def _set_payload(self, payload: Payload | None) -> None:
        if payload is None:
            payload = Payload(0.0, np.zeros(3), np.zeros((3, 3)))
        payload = Payload(
            float(payload.mass),
            _array(payload.com, (3,), "payload com"),
            _array(payload.inertia, (3, 3), "payload inertia"),
        )
        check_inertia(payload.mass, payload.inertia, "payload")
        self._payload = payload

    def _set_joint_dynamics(self, viscous: Any, coulomb: Any, armature: Any) -> None:
        n, joints = self.dof, self._joint_labels
        self._viscous = _per_joint(viscous, n, "viscous", 0.0, joints)
        self._coulomb = _per_joint(coulomb, n, "coulomb", 0.0, joints)
        self._armature = _per_joint(armature, n, "armature", 0.0, joints)
        for what, arr in (("viscous", self._viscous), ("coulomb", self._coulomb),
                          ("armature", self._armature)):
            bad = np.flatnonzero(arr < 0.0)
            if bad.size:
                raise ValueError(
                    f"joint '{self._joint_names[bad[0]]}': {what} must be >= 0, "
                    f"got {arr[bad[0]]}"
                )

    # ------------------------------------------------------------------ building
    @classmethod
    def irb6620(cls) -> Robot:
        """The ABB IRB 6620-150/2.2 (plant/data/irb6620.json; inertias are an estimate)."""
        text = resources.files("plant").joinpath("data/irb6620.json").read_text()
        return cls.from_dict(json.loads(text))

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> Robot:
        """Build from the JSON layout of plant/data/irb6620.json."""
        links = doc["links"]
        flange = doc.get("flange", {})
        return cls(
            name=doc.get("name", "robot"),
            link_names=[link["name"] for link in links],
            joint_names=[link["joint"] for link in links],
            joint_types=[link.get("type", REVOLUTE) for link in links],
            joint_origin=[link["origin_xyz"] for link in links],
            joint_rotation=[rotation_rpy(link.get("origin_rpy", (0, 0, 0))) for link in links],
            axis=[link["axis"] for link in links],
            mass=[link["mass"] for link in links],
            com=[link["com"] for link in links],
            inertia=[link["inertia_com"] for link in links],
            tip_origin=flange.get("origin_xyz", (0, 0, 0)),
            tip_rotation=flange.get("rotation"),
            gravity=doc.get("gravity", (0, 0, -9.81)),
            viscous=[link.get("viscous", 0.0) for link in links],
            coulomb=[link.get("coulomb", 0.0) for link in links],
            armature=[link.get("armature", 0.0) for link in links],
            position_limits=[link.get("position_limit", (-np.inf, np.inf)) for link in links],
            velocity_limits=[link.get("velocity_limit", np.inf) for link in links],
            torque_limits=[link.get("torque_limit", np.inf) for link in links],
            provenance=doc.get("provenance"),
        )

    def _replace(self, **changes: Any) -> Robot:
        """A robot with these constructor keywords changed and every other one kept."""
        kwargs = dict(
            name=self.name,
            link_names=self._link_names,
            joint_names=self._joint_names,
            joint_types=self._joint_types,
            joint_origin=self._joint_origin,
            joint_rotation=self._joint_rotation,
            axis=self._axis,
            mass=self._mass,
            com=self._com,
            inertia=self._inertia,
            tip_origin=self._tip_origin,
            tip_rotation=self._tip_rotation,
            gravity=self._gravity,
            payload=self._payload,
            viscous=self._viscous,
            coulomb=self._coulomb,
            armature=self._armature,
            position_limits=self._limits.position,
            velocity_limits=self._limits.velocity,
            torque_limits=self._limits.torque,
            tip_name=self._tip_name,
            visuals=self._visual_model,
        )
        kwargs.update({f.name: getattr(self._source, f.name) for f in fields(RobotSource)})
        kwargs.update(changes)
        return Robot(**kwargs)


    def scaled(self, mass_factor: float) -> Robot:
        """Every link mass and inertia, and the payload, times `mass_factor` (CoMs kept)."""
        f = float(mass_factor)
        if not np.isfinite(f) or f <= 0.0:
            raise ValueError(f"mass_factor must be finite and > 0, got {mass_factor}")
        p = self._payload
        return self._replace(
            mass=self._mass * f,
            inertia=self._inertia * f,
            payload=Payload(p.mass * f, p.com, p.inertia * f),
        )

    def with_masses(self, masses: Any) -> Robot:
        """New link masses; each inertia scales with its mass, CoMs kept (the model of the
        masses-only regressor)."""
        m = _array(masses, (self.dof,), "masses")
        for k in range(self.dof):
            if m[k] < 0.0:
                raise ValueError(f"link '{self._link_names[k]}': mass must be >= 0, got {m[k]}")
            if self._mass[k] == 0.0 and m[k] != 0.0:
                raise ValueError(
                    f"link '{self._link_names[k]}': massless link has no inertia to scale"
                )
        ratio = np.divide(m, self._mass, out=np.zeros(self.dof), where=self._mass > 0.0)
        return self._replace(mass=m, inertia=self._inertia * ratio[:, None, None])

    def with_payload(self, mass: float, com: Any = (0.0, 0.0, 0.0), inertia: Any = None) -> Robot:
        """A payload on the flange: CoM in flange axes, inertia about its CoM."""
        inertia = np.zeros((3, 3)) if inertia is None else inertia
        try:
            mass = float(mass)
        except (TypeError, ValueError):
            raise ValueError(f"payload mass must be a number, got {mass!r}") from None
        # The constructor checks com and inertia (shape, finiteness, physics).
        return self._replace(payload=Payload(mass, com, inertia))

    # ------------------------------------------------------------------ properties
    @property
    def dof(self) -> int:
        return len(self._joint_types)

    @property
    def link_names(self) -> list[str]:
        return list(self._link_names)

    @property
    def joint_names(self) -> list[str]:
        return list(self._joint_names)

    @property
    def joint_types(self) -> list[str]:
        return list(self._joint_types)

    @property
    def joint_axes(self) -> np.ndarray:
        """(n, 3): each joint's unit axis in its body frame (link(k)["axis"] for every k)."""
        return self._axis.copy()

    @property
    def joint_limits(self) -> JointLimits:
        return self._limits

    @property
    def masses(self) -> np.ndarray:
        """Link masses (payload excluded)."""
        return self._mass.copy()

    @property
    def mass_parameters(self) -> np.ndarray:
        """The vector m of tau = mass_regressor(...) @ m: link masses, then the payload
        mass when there is a payload."""
        if self._payload.mass > 0.0:
            return np.append(self._mass, self._payload.mass)
        return self._mass.copy()

    @property
    def payload(self) -> Payload:
        return self._payload

    @property
    def gravity(self) -> np.ndarray:
        return self._gravity.copy()

    @property
    def friction(self) -> tuple[np.ndarray, np.ndarray]:
        """(viscous, coulomb) per joint."""
        return self._viscous.copy(), self._coulomb.copy()

    @property
    def armature(self) -> np.ndarray:
        return self._armature.copy()

    def link(self, k: int) -> dict[str, Any]:
        """Link k's parameters: name, joint, type, origin, rotation, axis, mass, com, inertia."""
        return {
            "name": self._link_names[k],
            "joint": self._joint_names[k],
            "type": self._joint_types[k],
            "origin": self._joint_origin[k].copy(),
            "rotation": self._joint_rotation[k].copy(),
            "axis": self._axis[k].copy(),
            "mass": float(self._mass[k]),
            "com": self._com[k].copy(),
            "inertia": self._inertia[k].copy(),
        }

    @property
    def tip_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(rotation, origin) of the flange in the last body frame."""
        return self._tip_rotation.copy(), self._tip_origin.copy()

    @property
    def tip_name(self) -> str:
        """The name of the flange frame ("flange" unless the URDF tip was a named link)."""
        return self._tip_name

    @property
    def frames(self) -> list[str]:
        """Every named frame: the links of the loaded tree (moving bodies, the links merged
        into them, the base's links) and the flange, base to tip."""
        return list(self._source.frames)

    @property
    def frame_placements(self) -> dict[str, tuple[int, np.ndarray, np.ndarray]]:
        """name -> (body index, -1 for the base; rotation; origin in that body's frame)."""
        return {k: (b, R.copy(), p.copy()) for k, (b, R, p) in self._source.frames.items()}

    def _frame(self, name: str) -> tuple[int, np.ndarray, np.ndarray]:
        frames = self._source.frames
        try:
            return frames[name]
        except KeyError:
            raise ValueError(f"no frame {name!r}; frames: {', '.join(frames)}") from None

    def frame_pose(self, q: Any, name: str) -> np.ndarray:
        """(4, 4): the pose of frame `name` in the base frame."""
        k, R, p = self._frame(name)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        if k < 0:
            self.forward_kinematics(q)  # checks q
            return T
        return self.forward_kinematics(q)[k] @ T

    def frame_jacobian(self, q: Any, name: str) -> np.ndarray:
        """(6, n): [omega; v] of frame `name`'s origin = J qd, world axes (as `jacobian`)."""
        k, R, p = self._frame(name)
        fk = self.forward_kinematics(q)
        J = np.zeros((6, self.dof))
        if k < 0:
            return J
        point = fk[k, :3, :3] @ p + fk[k, :3, 3]
        for j in range(k + 1):
            h = fk[j, :3, :3] @ self._axis[j]  # the axis is fixed in its body
            if self._joint_types[j] == REVOLUTE:
                J[:3, j] = h
                J[3:, j] = np.cross(h, point - fk[j, :3, 3])
            else:
                J[3:, j] = h
        return J

    # ------------------------------------------------------------------ source and visuals
    @property
    def source(self) -> RobotSource:
        """Where this robot came from: frames, locks, inertia sources and repairs, the URDF
        load report (plant/source.py). The attributes below are its fields, copied."""
        return self._source

    @property
    def provenance(self) -> dict[str, Any]:
        """Where the numbers come from (the data file's or URDF's own note)."""
        return self._source.provenance

    @property
    def locked(self) -> dict[str, float]:
        """Joints of the source file held fixed (off the chain, or locked by request), by
        name, at the value they were merged at."""
        return dict(self._source.locked)

    @property
    def inertia_source(self) -> list[str]:
        """Per body where its inertia comes from: "given" (constructor), "urdf", "repaired",
        "estimated (...)" (from geometry), or several joined by "+"."""
        return list(self._source.inertia_source)

    @property
    def inertia_repairs(self) -> dict[str, Any]:
        """Per URDF link whose inertia `repair_inertia=True` replaced: before, after, the
        problem and the distance (plant/inertia.py)."""
        return json.loads(json.dumps(self._source.inertia_repairs))

    @property
    def loaded(self) -> dict[str, Any]:
        """How a URDF was loaded: {"urdf", "base", "tip", "lock"}; empty otherwise."""
        return json.loads(json.dumps(self._source.loaded))

    @property
    def visual_model(self) -> VisualModel:
        """What a viewer draws of this robot (plant/visuals.py)."""
        return self._visual_model

    @property
    def visuals(self) -> tuple[Visual, ...]:
        """The URDF's `<visual>` elements of every link of the robot (the moving bodies, the
        links merged into them, the base's links), base to tip: see `Visual`. Empty for a
        robot not read from a URDF, or one whose links have no visuals."""
        return self._visual_model.visuals

    def visual_pose(self, q: Any, visual: Visual) -> np.ndarray:
        """(4, 4): the pose of a visual's geometry frame in the base frame at `q`."""
        if visual.body < 0:
            self.forward_kinematics(q)  # checks q
            return visual.transform.copy()
        return self.forward_kinematics(q)[visual.body] @ visual.transform

    def description(self) -> dict[str, Any]:
        """Flat float arrays of every model parameter, as the C++ core and the FMU read them."""
        n = self.dof
        return {
            "dof": n,
            "type": np.array([0.0 if t == REVOLUTE else 1.0 for t in self._joint_types]),
            "R_joint": np.ascontiguousarray(self._joint_rotation.reshape(-1)),
            "p_joint": np.ascontiguousarray(self._joint_origin.reshape(-1)),
            "axis": np.ascontiguousarray(self._axis.reshape(-1)),
            "mass": self._mass.copy(),
            "com": np.ascontiguousarray(self._com.reshape(-1)),
            "I_com": np.ascontiguousarray(self._inertia.reshape(-1)),
            "R_tip": np.ascontiguousarray(self._tip_rotation.reshape(-1)),
            "p_tip": self._tip_origin.copy(),
            "gravity": self._gravity.copy(),
            "payload_mass": np.array([self._payload.mass]),
            "payload_com": self._payload.com.copy(),
            "payload_I_com": np.ascontiguousarray(self._payload.inertia.reshape(-1)),
            "viscous": self._viscous.copy(),
            "coulomb": self._coulomb.copy(),
            "armature": self._armature.copy(),
        }

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, dof={self.dof}, moving mass "
            f"{self._mass.sum() + self._payload.mass:.1f} kg)"
        )

    # ------------------------------------------------------------------ queries
    # Each is one C++ call; the C++ side checks shapes and finiteness. Pass `out` (a
    # preallocated float64 array of the result's shape) to avoid an allocation.
    def forward_kinematics(self, q: Any) -> np.ndarray:
        """(n+1, 4, 4): the pose of every body frame, then the flange, in the base frame."""
        return self._core.forward_kinematics(q)

    def tip_pose(self, q: Any) -> np.ndarray:
        """(4, 4): the flange pose in the base frame."""
        return self._core.tip_pose(q)

    def tip_positions(self, q: Any) -> np.ndarray:
        """(m, 3): the flange position in the base frame of each row of `q` (m, n), one
        C++ call for all rows (the same bits as tip_pose(q[i])[:3, 3])."""
        return self._core.tip_positions(q)

    def jacobian(self, q: Any, out: np.ndarray | None = None) -> np.ndarray:
        """(6, n): J = phi_t phi H (eq. 3.22); J qd = [omega; v] of the flange origin."""
        return self._core.jacobian(q, out)

    def tip_twist(self, q: Any, qd: Any) -> np.ndarray:
        """(6,): the flange twist [omega; v] (eq. 3.18), world axes."""
        return self._core.tip_twist(q, qd)

    def inverse_dynamics(
        self, q: Any, qd: Any, qdd: Any, f_tip: Any = None, out: np.ndarray | None = None
    ) -> np.ndarray:
        """tau = M qdd + C + J^T f_tip (eq. 3.42), friction and armature included."""
        return self._core.inverse_dynamics(q, qd, qdd, f_tip, out)

    def forward_dynamics(
        self, q: Any, qd: Any, tau: Any, f_tip: Any = None, out: np.ndarray | None = None
    ) -> np.ndarray:
        """qdd from the O(n) articulated-body recursion (never inverts M)."""
        return self._core.forward_dynamics(q, qd, tau, f_tip, out)

    def mass_solve(self, q: Any, b: Any, mass_scale: Any = None,
                   out: np.ndarray | None = None) -> np.ndarray:
        """M_hat(q)^-1 b in O(n), never forming M_hat: the mass matrix of this model with
        link i's mass and inertia scaled by mass_scale[i] (the payload last, as in
        `mass_parameters`; default all 1), armature unscaled."""
        if mass_scale is None:
            mass_scale = self._unit_scale
        return self._core.mass_solve(q, b, mass_scale, out)

    def mass_matrix(self, q: Any, out: np.ndarray | None = None) -> np.ndarray:
        """(n, n): the generalized mass matrix (eq. 3.43), armature on the diagonal."""
        return self._core.mass_matrix(q, out)

    def bias_forces(self, q: Any, qd: Any, out: np.ndarray | None = None) -> np.ndarray:
        """C(q, qd) of eq. 3.44: Coriolis, centrifugal, gravity and friction torques."""
        return self._core.bias_forces(q, qd, out)

    def gravity_torques(self, q: Any, out: np.ndarray | None = None) -> np.ndarray:
        """The joint torques that hold the robot still at q."""
        return self._core.gravity_torques(q, out)

    def mass_regressor(
        self, q: Any, qd: Any, qdd: Any, out: np.ndarray | None = None
    ) -> np.ndarray:
        """(n, len(mass_parameters)) W with W @ mass_parameters = rigid-body tau."""
        return self._core.mass_regressor(q, qd, qdd, out)

    def regressor(self, q: Any, qd: Any, qdd: Any, out: np.ndarray | None = None) -> np.ndarray:
        """(n, 10 n) Y with Y @ inertial_parameters = rigid-body tau."""
        return self._core.regressor(q, qd, qdd, out)

    @property
    def inertial_parameters(self) -> np.ndarray:
        """pi (10 n): per link [m, m c, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] about the body origin,
        body axes, payload merged into the last link."""
        return self._core.inertial_parameters()

    def energy(self, q: Any, qd: Any) -> tuple[float, float]:
        """(kinetic, potential) energy; potential is zero with every CoM at the base origin."""
        return self._core.energy(q, qd)
