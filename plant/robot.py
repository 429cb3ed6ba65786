"""The robot model: an immutable serial-chain description and its SOA dynamics.

`Robot` is the Model of the Model/Data split seen from Python: its parameters never
change after construction (`scaled`, `with_masses`, `with_payload` return new robots),
and each query is one call into the C++ core (plant/cpp/soa.cpp), which owns the
preallocated workspace.

Conventions (thesis chapter 3): spatial vectors are [angular; linear] in base (world)
axes; the Jacobian maps qd to the flange twist [omega; v_flange_origin]; `f_tip` is
the wrench the flange exerts on its environment, [torque about the flange origin;
force], in world axes (eq. 3.42: tau = M qdd + C + J^T F_t).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from . import _soa
from .inertia import check_link_inertia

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


def check_inertia(mass: float, inertia: np.ndarray, what: str) -> None:
    """Raise ValueError unless (mass, inertia about the CoM) is physically consistent:
    positive semi-definite and the triangle inequality (plant/inertia.py); a point mass
    (zero inertia) is."""
    problem = check_link_inertia(mass, inertia)
    if problem is not None:
        raise ValueError(f"{what}: {problem}")


def rotation_rpy(rpy: Any) -> np.ndarray:
    """URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rpy_from_rotation(R: np.ndarray) -> np.ndarray:
    """Inverse of rotation_rpy (pitch in [-pi/2, pi/2]). Roll comes from what is left of R
    once pitch and yaw are taken out, so it stays exact near gimbal lock (pitch = +-90 deg),
    where R's entries that would give roll and yaw directly are rounding noise."""
    pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    yaw = np.arctan2(R[1, 0], R[0, 0])  # noisy near lock, which roll then absorbs
    rest = rotation_rpy((0.0, pitch, yaw)).T @ R  # = Rx(roll)
    return np.array([np.arctan2(rest[2, 1], rest[1, 1]), pitch, yaw])


class Robot:
    """A serial chain of revolute and prismatic joints with SOA dynamics.

    Build one with `Robot.irb6620()`, `Robot.from_urdf(path)` or the constructor.
    All arrays are per joint/link, base to tip; frames: joint k's frame is placed in
    body k-1's frame by (`joint_rotation[k]`, `joint_origin[k]`), and body k's frame is
    the joint frame moved by q_k about/along `axis[k]`.
    """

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
        self.name = name
        self._link_names = list(link_names)
        self._joint_names = list(joint_names)
        self._joint_types = list(joint_types)
        joints = [f"joint '{name}'" for name in joint_names]
        links = [f"link '{name}'" for name in link_names]
        self._joint_origin = _array(joint_origin, (n, 3), "joint_origin", joints)
        self._joint_rotation = _array(joint_rotation, (n, 3, 3), "joint_rotation", joints)
        axis = _array(axis, (n, 3), "axis", joints)
        norms = np.linalg.norm(axis, axis=1)
        for k in range(n):
            if norms[k] < 1e-12:
                raise ValueError(f"joint '{joint_names[k]}': axis has zero length")
            R = self._joint_rotation[k]
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
                raise ValueError(f"joint '{joint_names[k]}': joint_rotation is not a rotation")
        self._axis = axis / norms[:, None]
        self._mass = _array(mass, (n,), "mass", links)
        self._com = _array(com, (n, 3), "com", links)
        self._inertia = _array(inertia, (n, 3, 3), "inertia", links)
        for k in range(n):
            check_inertia(self._mass[k], self._inertia[k], f"link '{link_names[k]}'")
        self._tip_origin = _array(tip_origin, (3,), "tip_origin")
        self._tip_rotation = (
            np.eye(3) if tip_rotation is None else _array(tip_rotation, (3, 3), "tip_rotation")
        )
        if not np.allclose(self._tip_rotation @ self._tip_rotation.T, np.eye(3), atol=1e-9):
            raise ValueError("tip_rotation is not a rotation")
        self._gravity = _array(gravity, (3,), "gravity")
        if payload is None:
            payload = Payload(0.0, np.zeros(3), np.zeros((3, 3)))
        payload = Payload(
            float(payload.mass),
            _array(payload.com, (3,), "payload com"),
            _array(payload.inertia, (3, 3), "payload inertia"),
        )
        check_inertia(payload.mass, payload.inertia, "payload")
        self._payload = payload

        def per_joint(value: Any, what: str, default: float, allow_inf: bool = False
                      ) -> np.ndarray:
            if value is None:
                return np.full(n, default)
            if np.ndim(value) == 0:  # one value for every joint
                value = np.full(n, value, dtype=object)
            return _array(value, (n,), what, joints, allow_inf)

        self._viscous = per_joint(viscous, "viscous", 0.0)
        self._coulomb = per_joint(coulomb, "coulomb", 0.0)
        self._armature = per_joint(armature, "armature", 0.0)
        for what, arr in (("viscous", self._viscous), ("coulomb", self._coulomb),
                          ("armature", self._armature)):
            bad = np.flatnonzero(arr < 0.0)
            if bad.size:
                raise ValueError(
                    f"joint '{joint_names[bad[0]]}': {what} must be >= 0, got {arr[bad[0]]}"
                )
        if position_limits is None:
            position_limits = np.tile([-np.inf, np.inf], (n, 1))
        pos = np.array(position_limits, dtype=float)
        if pos.shape != (n, 2) or np.any(np.isnan(pos)):
            raise ValueError(f"position_limits must have shape ({n}, 2) without NaN")
        for k in range(n):
            if pos[k, 0] > pos[k, 1]:
                raise ValueError(
                    f"joint '{joint_names[k]}': lower position limit {pos[k, 0]} "
                    f"is above the upper {pos[k, 1]}"
                )
        # Infinite means no limit.
        vel = per_joint(velocity_limits, "velocity_limits", np.inf, allow_inf=True)
        tor = per_joint(torque_limits, "torque_limits", np.inf, allow_inf=True)
        for what, arr in (("velocity_limits", vel), ("torque_limits", tor)):
            bad = np.flatnonzero(~(arr > 0.0))
            if bad.size:
                raise ValueError(
                    f"joint '{joint_names[bad[0]]}': {what} must be > 0 (inf for none), "
                    f"got {arr[bad[0]]}"
                )
        self._limits = JointLimits(pos, vel, tor)
        for arr in (pos, vel, tor):
            arr.setflags(write=False)
        self.provenance = dict(provenance or {})
        # Named frames: name -> (body index, -1 for the base; rotation; origin in that body).
        self._tip_name = str(tip_name)
        placed: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        for fname, (k, R, p) in (frames or {}).items():
            k = int(k)
            if not -1 <= k < n:
                raise ValueError(f"frame '{fname}': body index {k} is not in [-1, {n - 1}]")
            placed[str(fname)] = (k, _array(R, (3, 3), f"frame '{fname}' rotation"),
                                  _array(p, (3,), f"frame '{fname}' origin"))
        for k, lname in enumerate(self._link_names):
            placed.setdefault(lname, (k, np.eye(3), np.zeros(3)))
        placed[self._tip_name] = (n - 1, self._tip_rotation.copy(), self._tip_origin.copy())
        self._frames = placed
        self._locked = {str(k): float(v) for k, v in (locked or {}).items()}
        if inertia_source is None:
            inertia_source = ["given"] * n
        if len(inertia_source) != n:
            raise ValueError(f"inertia_source needs {n} entries, got {len(inertia_source)}")
        self._inertia_source = [str(x) for x in inertia_source]
        self._inertia_repairs = dict(inertia_repairs or {})
        self._loaded = dict(loaded or {})
        visuals = tuple(visuals or ())
        for v in visuals:
            if not isinstance(v, Visual):
                raise ValueError(f"visuals must be plant.robot.Visual entries, got {v!r}")
            if not -1 <= v.body < n:
                raise ValueError(f"visual of link '{v.link}': body index {v.body} is not in "
                                 f"[-1, {n - 1}]")
        self._visuals = visuals
        self._core = _soa.Core(self.description(), self._link_names)
        self._unit_scale = np.ones(len(self.mass_parameters))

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

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        *,
        base: str | None = None,
        tip: str | None = None,
        lock: dict[str, float] | None = None,
        estimate_inertia: dict[str, float] | None = None,
        repair_inertia: bool = False,
        package_dirs: Any = None,
        tip_link: str | None = None,
    ) -> Robot:
        """The serial chain from `base` (default: the root link) to `tip` of a URDF tree.

        Fixed joints and locked moving joints off the chain merge their links into the body
        they hang from (the links stay named frames); `lock` gives joint values (default 0
        clipped into range; mimic joints follow their leader). Without `tip` the chain ends
        where the moving joints do and the flange is `tool0` if present (REP-199).
        `estimate_inertia={"total_mass": kg}` or `{"density": kg/m^3}` estimates links
        without inertia from their geometry (meshes' `package://` through `package_dirs`);
        `repair_inertia=True` replaces non-physical link inertias by the nearest consistent
        ones (plant/inertia.py). `tip_link` is the former name of `tip`. See plant/urdf.py.
        """
        from .urdf import read_urdf

        if tip_link is not None:
            if tip is not None and tip != tip_link:
                raise ValueError("pass tip= or tip_link= (its former name), not both")
            tip = tip_link
        return read_urdf(cls, Path(path), base=base, tip=tip, lock=lock,
                         estimate_inertia=estimate_inertia, repair_inertia=repair_inertia,
                         package_dirs=package_dirs)

    def to_urdf(self, path: str | Path) -> Path:
        """Write this robot as URDF (payload as a fixed link on the flange)."""
        from .urdf import write_urdf

        return write_urdf(self, Path(path))

    def _replace(self, **changes: Any) -> Robot:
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
            provenance=self.provenance,
            tip_name=self._tip_name,
            frames=self._frames,
            locked=self._locked,
            inertia_source=self._inertia_source,
            inertia_repairs=self._inertia_repairs,
            loaded=self._loaded,
            visuals=self._visuals,
        )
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
        return list(self._frames)

    @property
    def frame_placements(self) -> dict[str, tuple[int, np.ndarray, np.ndarray]]:
        """name -> (body index, -1 for the base; rotation; origin in that body's frame)."""
        return {k: (b, R.copy(), p.copy()) for k, (b, R, p) in self._frames.items()}

    def _frame(self, name: str) -> tuple[int, np.ndarray, np.ndarray]:
        try:
            return self._frames[name]
        except KeyError:
            raise ValueError(f"no frame {name!r}; frames: {', '.join(self._frames)}") from None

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

    @property
    def locked(self) -> dict[str, float]:
        """Joints of the source file held fixed (off the chain, or locked by request), by
        name, at the value they were merged at."""
        return dict(self._locked)

    @property
    def inertia_source(self) -> list[str]:
        """Per body where its inertia comes from: "given" (constructor), "urdf", "repaired",
        "estimated (...)" (from geometry), or several joined by "+"."""
        return list(self._inertia_source)

    @property
    def inertia_repairs(self) -> dict[str, Any]:
        """Per URDF link whose inertia `repair_inertia=True` replaced: before, after, the
        problem and the distance (plant/inertia.py)."""
        return json.loads(json.dumps(self._inertia_repairs))

    @property
    def loaded(self) -> dict[str, Any]:
        """How a URDF was loaded: {"urdf", "base", "tip", "lock"}; empty otherwise."""
        return json.loads(json.dumps(self._loaded))

    @property
    def visuals(self) -> tuple[Visual, ...]:
        """The URDF's `<visual>` elements of every link of the robot (the moving bodies, the
        links merged into them, the base's links), base to tip: see `Visual`. Empty for a
        robot not read from a URDF, or one whose links have no visuals."""
        return self._visuals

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
