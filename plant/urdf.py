"""URDF reading and writing (xml.etree only; meshes through trimesh when estimating inertia).

Reading takes the serial chain of moving joints out of a URDF kinematic tree, the way
KDL's `getChain(base, tip)` does, and maps it onto `Robot`:
- the chain is the path from `base` (default: the root link) to `tip`; its revolute,
  continuous (a revolute without position limits) and prismatic joints become the robot's
  joints, the child link of each is the body that joint moves;
- every other link hangs from one chain body (or from the base) through fixed joints and
  *locked* moving joints (fingers, a head, a second arm): its inertia is merged into that
  body (mass, CoM and inertia combined exactly, parallel-axis theorem) and it stays a named
  frame (`Robot.frames`, `Robot.frame_pose`, `Robot.frame_jacobian`);
- a locked joint sits at `lock[name]`, else at 0 clipped into its range; a mimic joint
  follows its leader's locked value (multiplier and offset honoured); a `<mimic>` on a fixed
  joint is ignored (as Pinocchio does). A mimic joint on the chain, or one off the chain whose
  leader moves on it, is refused: its value would not be an independent coordinate;
- without `tip`: when the moving joints form one path, the chain ends at its last moving
  body and the flange is `tool0` if that frame hangs from it (REP-199), else the body's
  origin; when they branch, the error lists the candidate tips;
- links before the first chain joint are the base: fixed to the world, their transforms
  prefix the first joint's origin and their inertia plays no part;
- a moving body without mass even after merging (a kinematics-only description) is refused
  naming its links, unless `estimate_inertia` asks to estimate it from the geometry;
- a link inertia that is not physical (not positive semi-definite, or against the triangle
  inequality) is refused naming the link and `<inertia>`; `repair_inertia=True` replaces it by
  the nearest consistent one instead (`plant.inertia.nearest_consistent`) and records it;
- `<limit>` without `effort` or `velocity` (or with 0, how many exporters say "not given")
  means no torque or speed limit (infinite, shown as "unlimited" by `soacosim robot info`);
  a revolute or prismatic joint without `<limit>` is read as unlimited (urdfdom would reject
  the file); planar and floating joints are errors that name the joint;
- a fixed leaf link "payload" on the flange of a file `write_urdf` wrote is read back as the
  robot's payload;
- every link's `<visual>` elements (box, cylinder, sphere, mesh; `<material>` colour inline
  or by name) become `Robot.visuals`, placed on the body the link moves with (through the
  same fixed and locked joints as its inertia). Mesh names are resolved (`package://pkg/..`:
  `package_dirs`, then the folders above the URDF, then ROS_PACKAGE_PATH; other names
  relative to the URDF's folder) but not read; a mesh that is not found, or a visual that
  cannot be drawn, is kept with its `problem` (a viewer draws that body as lines) and never
  fails the load: visuals play no part in the dynamics.

URDF has no gravity, armature or infinity. `write_urdf` stores gravity, armature, provenance,
the tip frame's name, the locks and the inertia sources as JSON in a `<!-- soacosim: {...} -->`
comment that `read_urdf` reads back; an infinite limit is written as +-DBL_MAX (urdfdom,
Pinocchio's parser, rejects "inf"), and read back as infinite. Floats are written with `repr`,
so a round trip is exact up to the rpy <-> rotation conversion (~1e-16).
"""

from __future__ import annotations

import json
import sys
import warnings as _warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .inertia import (
    MeshOutside,
    check_link_inertia,
    estimate_link_inertias,
    nearest_consistent,
    resolve_mesh,
)
from .robot import PRISMATIC, REVOLUTE, Payload, Robot
from .spatial import parallel_axis, rotation_rpy, rpy_from_rotation
from .visuals import VISUAL_GEOMETRIES, Visual, VisualModel

_MOVABLE = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}
_UNSUPPORTED = {"floating", "planar"}
_BIG = sys.float_info.max  # stands for an infinite limit
_META = "soacosim:"
_PAYLOAD_LINK = "payload"
_FLANGE_LINK = "flange"
_REP199_TIP = "tool0"


class _Body:
    """Rigid-body parameters about the CoM, in one frame; merged in place (fixed joints)."""

    def __init__(self) -> None:
        self.mass = 0.0
        self.com = np.zeros(3)
        self.inertia = np.zeros((3, 3))

    def add(self, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
        if mass == 0.0 and not np.any(inertia):
            return
        if self.mass == 0.0 and not np.any(self.inertia):
            # Keep a single link's numbers untouched, so a round trip is exact.
            self.mass, self.com, self.inertia = mass, com.copy(), inertia.copy()
            return
        total = self.mass + mass
        c = (self.mass * self.com + mass * com) / total if total > 0.0 else self.com
        self.inertia = (self.inertia + parallel_axis(self.mass, self.com - c) + inertia
                        + parallel_axis(mass, com - c))
        self.mass, self.com = total, c


@dataclass
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    R: np.ndarray
    p: np.ndarray
    axis: np.ndarray
    elem: ET.Element
    mimic: tuple[str, float, float] | None = None  # leader, multiplier, offset
    lower: float = -np.inf
    upper: float = np.inf

    @property
    def movable(self) -> bool:
        return self.type in _MOVABLE


@dataclass
class _Tree:
    links: dict[str, ET.Element]
    joints: dict[str, _Joint]
    parent_joint: dict[str, _Joint]
    child_joints: dict[str, list[_Joint]] = field(default_factory=dict)
    root: str = ""

    def subtree(self, link: str) -> list[str]:
        """`link` and every link outboard of it, parents before children."""
        out, stack = [], [link]
        while stack:
            name = stack.pop()
            out.append(name)
            stack.extend(j.child for j in reversed(self.child_joints.get(name, [])))
        return out

    def path(self, base: str, tip: str) -> list[_Joint] | None:
        """The joints from `base` out to `tip`, or None when `tip` is not outboard of it."""
        out: list[_Joint] = []
        link = tip
        while link != base:
            joint = self.parent_joint.get(link)
            if joint is None:
                return None
            out.append(joint)
            link = joint.parent
        return out[::-1]


def _fail(path: Path, msg: str) -> ValueError:
    return ValueError(f"{path}: {msg}")


def _floats(text: str | None, count: int, what: str, path: Path) -> np.ndarray:
    if text is None:
        raise _fail(path, f"{what} is missing")
    parts = text.split()
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise _fail(path, f"{what}: {text!r} is not a list of {count} numbers") from None
    if values.shape != (count,):
        raise _fail(path, f"{what}: {text!r} is not a list of {count} numbers")
    if not np.all(np.isfinite(values)):
        raise _fail(path, f"{what}: {text!r} is not finite")
    return values


def _float(elem: ET.Element, attr: str, what: str, path: Path, default: float | None) -> float:
    text = elem.get(attr)
    if text is None:
        if default is None:
            raise _fail(path, f"{what}: attribute '{attr}' is missing")
        return default
    try:
        value = float(text)
    except ValueError:
        raise _fail(path, f"{what}: {attr}={text!r} is not a number") from None
    if np.isnan(value):
        raise _fail(path, f"{what}: {attr} is NaN")
    if abs(value) >= _BIG:
        return float(np.sign(value) * np.inf)
    return value


def _origin(elem: ET.Element | None, what: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of an <origin> child (identity when absent)."""
    if elem is None:
        return np.eye(3), np.zeros(3)
    xyz = _floats(elem.get("xyz", "0 0 0"), 3, f"{what} origin xyz", path)
    rpy = _floats(elem.get("rpy", "0 0 0"), 3, f"{what} origin rpy", path)
    return rotation_rpy(rpy), xyz


def _inertial(link: ET.Element, path: Path, repair: bool, repairs: dict[str, Any],
              merged: bool = False) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(mass, CoM, inertia about the CoM) of a link in its own frame; None without
    <inertial>. A link `merged` into another body (a fixed joint) is checked on that
    body, after merging (lock_and_merge), not here."""
    name = link.get("name")
    what = f"link '{name}'"
    inertial = link.find("inertial")
    if inertial is None:
        return None
    R, com = _origin(inertial.find("origin"), what + " inertial", path)
    mass_el = inertial.find("mass")
    if mass_el is None:
        raise _fail(path, f"{what}: <inertial> has no <mass>")
    mass = _float(mass_el, "value", f"{what} mass", path, None)
    in_el = inertial.find("inertia")
    if in_el is None:
        raise _fail(path, f"{what}: <inertial> has no <inertia>")
    v = {a: _float(in_el, a, f"{what} inertia", path, None)
         for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    if not all(np.isfinite(x) for x in v.values()) or not np.isfinite(mass):
        raise _fail(path, f"{what}: mass and inertia must be finite")
    inertia = np.array(
        [
            [v["ixx"], v["ixy"], v["ixz"]],
            [v["ixy"], v["iyy"], v["iyz"]],
            [v["ixz"], v["iyz"], v["izz"]],
        ]
    )
    problem = None if merged else check_link_inertia(mass, inertia, "<inertia>")
    if merged and mass < 0.0:
        problem = f"mass must be >= 0, got {mass}"
    if problem is not None:
        if not repair or mass <= 0.0:
            hint = "" if mass <= 0.0 else " (or pass repair_inertia=True to use the nearest " \
                                          "physically consistent inertia)"
            raise _fail(path, f"{what} <inertial>: {problem}{hint}")
        fixed, distance = nearest_consistent(inertia)
        repairs[name] = {"before": inertia.tolist(), "after": fixed.tolist(),
                         "distance": distance, "problem": problem}
        inertia = fixed
    if not np.array_equal(R, np.eye(3)):
        inertia = R @ inertia @ R.T
    return mass, com, inertia


def _rgba(elem: ET.Element | None, what: str, path: Path
          ) -> tuple[float, float, float, float] | None:
    """A <material>'s <color rgba>, or None when it has none."""
    color = None if elem is None else elem.find("color")
    if color is None:
        return None
    values = _floats(color.get("rgba"), 4, f"{what} material color rgba", path)
    if np.any(values < 0.0) or np.any(values > 1.0):
        raise _fail(path, f"{what} material color rgba: {color.get('rgba')!r} is not 4 "
                          "numbers in [0, 1]")
    return tuple(float(x) for x in values)  # type: ignore[return-value]


def _materials(root: ET.Element, path: Path) -> dict[str, tuple[float, float, float, float]]:
    """Named colours as urdfdom (so RViz and Pinocchio) resolves them: a material name is
    global and its first definition wins: the robot's top-level <material>s, then those
    defined inside links' <visual>s, links in name order (urdfdom's std::map)."""
    out: dict[str, tuple[float, float, float, float]] = {}
    links = sorted(root.findall("link"), key=lambda el: el.get("name") or "")
    for mat in [*root.findall("material"), *(m for el in links
                                             for m in el.findall("visual/material"))]:
        name = mat.get("name")
        if name and name not in out:
            try:
                rgba = _rgba(mat, f"material '{name}'", path)
            except ValueError:
                continue  # reported by the visual that uses it
            if rgba is not None:
                out[name] = rgba
    return out


def _mesh_file(filename: str, path: Path, package_dirs: Any) -> tuple[str | None, str | None]:
    """(resolved file, None) or (None, why not) for a <mesh filename>."""
    if not filename:
        return None, "<mesh> has no filename"
    try:
        return str(resolve_mesh(filename, path, package_dirs).resolve()), None
    except MeshOutside as exc:
        return None, f"{exc}; skipped"
    except ValueError:
        pass
    if filename.startswith("package://"):
        pkg = filename[len("package://"):].partition("/")[0]
        return None, (f"mesh {filename!r} not found (no folder '{pkg}' holding it above the "
                      "URDF, in package_dirs or in ROS_PACKAGE_PATH)")
    name = filename[len("file://"):] if filename.startswith("file://") else filename
    file = Path(name) if Path(name).is_absolute() else path.parent / name
    return None, f"mesh {filename!r} not found (no file {file})"


def _visual(el: ET.Element, link: str, body: int, R_l: np.ndarray, p_l: np.ndarray,
            materials: dict[str, tuple[float, float, float, float]], path: Path,
            package_dirs: Any) -> Visual:
    """One <visual> of `link`, whose pose in body `body` is (R_l, p_l); a problem is kept in
    the Visual, never raised."""
    what = f"link '{link}' <visual>"
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_l, p_l
    geometry, size, filename, file = "", (), "", None
    rgba, material = None, None
    try:
        R_v, p_v = _origin(el.find("origin"), what, path)
        T[:3, :3], T[:3, 3] = R_l @ R_v, p_l + R_l @ p_v
        geom = el.find("geometry")
        shape = None if geom is None or len(geom) == 0 else geom[0]
        if shape is None:
            raise _fail(path, f"{what} has no <geometry>")
        geometry = shape.tag
        if geometry not in VISUAL_GEOMETRIES:
            raise _fail(path, f"{what}: geometry <{geometry}> is not one of "
                              f"{', '.join(VISUAL_GEOMETRIES)}")
        if geometry == "box":
            size = tuple(_floats(shape.get("size"), 3, f"{what} box size", path))
        elif geometry == "cylinder":
            size = (_float(shape, "radius", f"{what} cylinder", path, None),
                    _float(shape, "length", f"{what} cylinder", path, None))
        elif geometry == "sphere":
            size = (_float(shape, "radius", f"{what} sphere", path, None),)
        else:
            text = shape.get("scale", "1 1 1")
            scale = (_floats(text, 1, f"{what} mesh scale", path) if len(text.split()) == 1
                     else _floats(text, 3, f"{what} mesh scale", path))
            size = tuple(np.broadcast_to(scale, (3,)).tolist())
            filename = shape.get("filename", "")
        size = tuple(float(x) for x in size)
        if not all(np.isfinite(size)) or (geometry != "mesh" and min(size) < 0.0):
            raise _fail(path, f"{what}: {geometry} size {list(size)} must be finite and >= 0")
        mat = el.find("material")
        if mat is not None:
            material = mat.get("name")
            rgba = _rgba(mat, what, path)
            if material in materials:  # a name defined before wins over this colour
                rgba = materials[material]
        if geometry == "mesh":
            file, problem = _mesh_file(filename, path, package_dirs)
            if problem is not None:
                return Visual(body, link, geometry, T, size, filename, None, rgba, material,
                              problem)
    except ValueError as exc:
        problem = str(exc).removeprefix(f"{path}: ")
        return Visual(body, link, geometry, T, size, filename, None, rgba, material, problem)
    return Visual(body, link, geometry, T, size, filename, file, rgba, material)


def _parse(path: Path) -> ET.Element:
    # Keep comments: the soacosim metadata lives in one.
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    try:
        root = ET.parse(path, parser=parser).getroot()
    except ET.ParseError as exc:
        raise _fail(path, f"malformed XML ({exc})") from None
    except OSError as exc:
        raise _fail(path, f"cannot read ({exc.strerror})") from None
    if root.tag != "robot":
        raise _fail(path, f"root element is <{root.tag}>, expected <robot>")
    return root


def _metadata(root: ET.Element, path: Path) -> dict[str, Any]:
    for node in root:
        if node.tag is ET.Comment and node.text and node.text.strip().startswith(_META):
            try:
                meta = json.loads(node.text.strip()[len(_META):])
            except json.JSONDecodeError as exc:
                raise _fail(path, f"soacosim comment is not valid JSON ({exc})") from None
            if not isinstance(meta, dict):
                raise _fail(path, "soacosim comment is not a JSON object")
            return meta
    return {}


def _tree(root: ET.Element, path: Path) -> _Tree:
    links: dict[str, ET.Element] = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise _fail(path, "a <link> has no name")
        if name in links:
            raise _fail(path, f"link '{name}' is defined twice")
        links[name] = link
    if not links:
        raise _fail(path, "no <link> elements")
    joints: dict[str, _Joint] = {}
    parent_joint: dict[str, _Joint] = {}
    child_joints: dict[str, list[_Joint]] = {}
    for el in root.findall("joint"):
        name = el.get("name")
        if not name:
            raise _fail(path, "a <joint> has no name")
        if name in joints:
            raise _fail(path, f"joint '{name}' is defined twice")
        what = f"joint '{name}'"
        jtype = el.get("type")
        if jtype in _UNSUPPORTED:
            raise _fail(path, f"{what}: {jtype} joints are not supported "
                              "(serial chains on a fixed base only)")
        if jtype not in _MOVABLE and jtype != "fixed":
            raise _fail(path, f"{what}: unknown joint type {jtype!r}")
        ends = []
        for tag in ("parent", "child"):
            end = el.find(tag)
            link_name = None if end is None else end.get("link")
            if not link_name:
                raise _fail(path, f"{what}: no <{tag} link=...>")
            if link_name not in links:
                raise _fail(path, f"{what}: {tag} link '{link_name}' is not defined")
            ends.append(link_name)
        R, p = _origin(el.find("origin"), what, path)
        axis = np.array([1.0, 0.0, 0.0])
        joint = _Joint(name, jtype, ends[0], ends[1], R, p, axis, el)  # type: ignore[arg-type]
        if joint.movable:
            axis_el = el.find("axis")
            joint.axis = _floats(axis_el.get("xyz") if axis_el is not None else "1 0 0", 3,
                                 f"{what} axis", path)
            if np.linalg.norm(joint.axis) < 1e-12:
                raise _fail(path, f"{what}: axis has zero length")
            lim = el.find("limit")
            if lim is not None and jtype != "continuous":
                # URDF's default for a missing lower/upper is 0.
                joint.lower = _float(lim, "lower", f"{what} limit", path, 0.0)
                joint.upper = _float(lim, "upper", f"{what} limit", path, 0.0)
                if joint.lower > joint.upper:
                    raise _fail(path, f"{what}: limit lower {joint.lower} is above upper "
                                      f"{joint.upper}")
            mimic = el.find("mimic")
            if mimic is not None:  # ignored on a fixed joint, as Pinocchio does
                leader = mimic.get("joint")
                if not leader:
                    raise _fail(path, f"{what}: <mimic> has no joint=")
                joint.mimic = (leader,
                               _float(mimic, "multiplier", f"{what} mimic", path, 1.0),
                               _float(mimic, "offset", f"{what} mimic", path, 0.0))
        if joint.child in parent_joint:
            raise _fail(path, f"link '{joint.child}' is the child of two joints, "
                              f"'{parent_joint[joint.child].name}' and '{name}'")
        joints[name] = joint
        parent_joint[joint.child] = joint
        child_joints.setdefault(joint.parent, []).append(joint)
    roots = [name for name in links if name not in parent_joint]
    if len(roots) != 1:
        raise _fail(path, f"expected one root link, found {len(roots)}: {roots}")
    tree = _Tree(links, joints, parent_joint, child_joints, roots[0])
    reached = set(tree.subtree(roots[0]))
    if len(reached) != len(links):
        raise _fail(path, f"links {sorted(set(links) - reached)} are not connected to the "
                          f"tree from root link '{roots[0]}'")
    return tree


def _moving_below(tree: _Tree, link: str, locked: set[str]) -> bool:
    for j in tree.child_joints.get(link, []):
        if (j.movable and j.name not in locked) or _moving_below(tree, j.child, locked):
            return True
    return False


def _default_tip(tree: _Tree, base: str, locked: set[str], path: Path) -> str:
    """The chain's end when the moving joints form one path (see the module docstring)."""
    link = base
    last_body = None
    while True:
        branches = [j for j in tree.child_joints.get(link, [])
                    if (j.movable and j.name not in locked) or _moving_below(tree, j.child, locked)]
        if not branches:
            break
        if len(branches) > 1:
            leaves = sorted(x for x in tree.subtree(link) if not tree.child_joints.get(x))
            raise _fail(path, f"the moving joints branch at link '{link}' (into "
                              f"{', '.join(repr(j.name) for j in branches)}): pass tip= one of: "
                              f"{', '.join(leaves)} (or any link on the way); the joints off "
                              "the chain are then locked (see lock=)")
        joint = branches[0]
        if joint.movable and joint.name not in locked:
            last_body = joint.child
        link = joint.child
    if last_body is None:
        raise _fail(path, f"no movable (revolute, continuous or prismatic) joint outboard of "
                          f"link '{base}'")
    if _REP199_TIP in tree.subtree(last_body):
        between = tree.path(last_body, _REP199_TIP) or []
        if all(not j.movable or j.name in locked for j in between):
            return _REP199_TIP
    return last_body


def _check_lock(tree: _Tree, lock: dict[str, Any], path: Path) -> dict[str, float]:
    out: dict[str, float] = {}
    if not isinstance(lock, dict):
        raise _fail(path, f"lock must be a dict of joint name -> value, got {lock!r}")
    movable = [j.name for j in tree.joints.values() if j.movable]
    for name, value in lock.items():
        joint = tree.joints.get(name)
        if joint is None:
            raise _fail(path, f"lock: '{name}' is not a joint of this file; its moving joints "
                              f"are: {', '.join(movable)}")
        if not joint.movable:
            raise _fail(path, f"lock: joint '{name}' is fixed already; lock only moving "
                              f"joints ({', '.join(movable)})")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise _fail(path, f"lock: joint '{name}': value {value!r} is not a number") from None
        if not np.isfinite(v):
            raise _fail(path, f"lock: joint '{name}': value {v} is not finite")
        if not joint.lower <= v <= joint.upper:
            raise _fail(path, f"lock: joint '{name}': value {v} is outside its range "
                              f"[{joint.lower}, {joint.upper}]")
        out[name] = v
    return out


def parse_locks(items: list[str] | None, what: str = "--lock") -> dict[str, float]:
    """{"joint": value} from command-line items "joint=value"."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = None
        if not sep or not name or value is None:
            raise ValueError(f"{what} {item!r}: expected JOINT=VALUE, e.g. "
                             f"{what} panda_finger_joint1=0.02")
        out[name] = value
    return out


def _joint_transform(joint: _Joint, value: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of the child link in the parent link at joint value `value`."""
    if not joint.movable or value == 0.0:
        return joint.R, joint.p
    u = joint.axis / np.linalg.norm(joint.axis)
    if joint.type == "prismatic":
        return joint.R, joint.p + joint.R @ (u * value)
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    rot = np.eye(3) + np.sin(value) * K + (1.0 - np.cos(value)) * (K @ K)  # eq. 2.14
    return joint.R @ rot, joint.p


# ---------------------------------------------------------------------- reading, in stages
# read_urdf is the pipeline parse_urdf -> select_chain -> lock_and_merge -> check_chain ->
# build_robot; each stage takes the records of the ones before, so a test or a tool can stop
# after any of them. Errors are raised in the order the stages run.
@dataclass
class UrdfDocument:
    """What parse_urdf read: the file, its XML root, the soacosim metadata comment
    (`write_urdf`'s, else empty), the kinematic tree, and the `lock` values checked
    against it."""

    path: Path
    root: ET.Element
    meta: dict[str, Any]
    tree: _Tree
    locks: dict[str, float]


@dataclass
class Chain:
    """What select_chain chose: the base and tip links, and the moving joints between them
    that are not locked, base to tip (the robot's joints)."""

    base: str
    tip: str
    joints: list[_Joint]


@dataclass
class MergedChain:
    """What lock_and_merge made of every link outboard of the base: the body it moves with
    (`body_of`, -1 the base) and its pose in that body's frame, each chain joint's frame in
    its parent body (`placement`), the value of each locked moving joint, and per body the
    merged inertia (`bodies`) and its links (`members`); the payload of a file
    `write_urdf` wrote; per link where its inertia came from, and the inertias repaired."""

    body_of: dict[str, int]
    pose: dict[str, tuple[np.ndarray, np.ndarray]]
    placement: list[tuple[np.ndarray, np.ndarray]]
    locked: dict[str, float]
    bodies: list[_Body]
    members: list[list[str]]
    payload_link: str | None
    payload: Payload | None
    link_inertia_source: dict[str, str]
    repairs: dict[str, Any]
    placeholders: list[str] = field(default_factory=list)  # merged fixed links, named


# A fixed link whose mass and every inertia entry are at most this is an exporter's
# placeholder (some vendors' URDFs give flanges and tool frames 1e-8 everywhere): its
# inertia cannot be consistent on its own and does not matter in the body it joins. A link
# whose mass and inertia are exactly zero is a massless frame, not a placeholder: no warning.
PLACEHOLDER = 1e-6


@dataclass
class ChainData:
    """What check_chain read and checked for each chain joint (limits, friction, armature),
    the file's gravity and provenance, and the warnings of this load."""

    position_limits: list[tuple[float, float]]
    velocity_limits: list[float]
    torque_limits: list[float]
    viscous: list[float]
    coulomb: list[float]
    armature: list[float]
    gravity: Any
    provenance: dict[str, Any]
    warnings: list[str]


def parse_urdf(path: Path, lock: dict[str, Any] | None = None) -> UrdfDocument:
    """Stage 1: read the file into its kinematic tree (links, joints, their limits, axes and
    mimics), its soacosim metadata, and `lock` checked against the tree's joints."""
    path = Path(path)
    root = _parse(path)
    meta = _metadata(root, path)
    tree = _tree(root, path)
    locks = _check_lock(tree, lock or {}, path)
    return UrdfDocument(path, root, meta, tree, locks)


def select_chain(doc: UrdfDocument, base: str | None = None, tip: str | None = None) -> Chain:
    """Stage 2: the serial chain from `base` (default: the root link) to `tip` (default: the
    metadata's tip, else `_default_tip`), refusing a tip off the tree, a chain without an
    unlocked moving joint, and a mimic joint on the chain."""
    path, tree, locks = doc.path, doc.tree, doc.locks
    if base is None:
        base = tree.root
    elif base not in tree.links:
        raise _fail(path, f"base '{base}' is not a link of this file (root link: "
                          f"'{tree.root}')")
    if tip is None:
        tip = doc.meta.get("tip") if doc.meta.get("tip") in tree.links else None
    if tip is None:
        tip = _default_tip(tree, base, set(locks), path)
    elif tip not in tree.links:
        raise _fail(path, f"tip '{tip}' is not a link of this file")
    route = tree.path(base, tip)
    if route is None:
        raise _fail(path, f"tip '{tip}' is not outboard of base '{base}'")
    chain = [j for j in route if j.movable and j.name not in locks]
    if not chain:
        raise _fail(path, f"no movable (revolute, continuous or prismatic) joint between base "
                          f"'{base}' and tip '{tip}' that is not locked")
    for j in chain:
        if j.mimic is not None:
            raise _fail(path, f"joint '{j.name}' on the chain from '{base}' to '{tip}' mimics "
                              f"joint '{j.mimic[0]}', so it is not an independent coordinate: "
                              f"lock it (lock={{'{j.name}': value}}) or choose a tip that "
                              "leaves it off the chain")
    return Chain(base, tip, chain)


def _place_links(doc: UrdfDocument, chain: Chain
                 ) -> tuple[dict[str, int], dict[str, tuple[np.ndarray, np.ndarray]],
                            list[tuple[np.ndarray, np.ndarray]], dict[str, float]]:
    """(body_of, pose, placement, locked) of MergedChain: every locked joint at its value
    (given, mimicking its leader, or 0 clipped into range), every link placed on its body."""
    path, tree, locks = doc.path, doc.tree, doc.locks
    chain_names = {j.name for j in chain.joints}
    values: dict[str, float] = {}

    def locked_value(joint: _Joint, seen: tuple[str, ...] = ()) -> float:
        if joint.name in values:
            return values[joint.name]
        if joint.name in locks:
            v = locks[joint.name]
        elif joint.mimic is not None:
            if joint.mimic[0] not in tree.joints:
                raise _fail(path, f"joint '{joint.name}': mimics joint '{joint.mimic[0]}', "
                                  f"which is not defined; lock it (lock={{'{joint.name}': "
                                  "value})")
            leader = tree.joints[joint.mimic[0]]
            if leader.name in chain_names:
                raise _fail(path, f"joint '{joint.name}' is off the chain (locked) but mimics "
                                  f"joint '{leader.name}', which moves on it: lock it "
                                  f"explicitly (lock={{'{joint.name}': value}}) or choose a "
                                  f"tip on its branch")
            if leader.name in seen:
                raise _fail(path, f"joint '{joint.name}': mimic joints form a cycle")
            v = joint.mimic[1] * locked_value(leader, (*seen, joint.name)) + joint.mimic[2]
        else:
            v = float(np.clip(0.0, joint.lower, joint.upper))
        values[joint.name] = v
        return v

    base = chain.base
    body_of: dict[str, int] = {base: -1}
    pose: dict[str, tuple[np.ndarray, np.ndarray]] = {base: (np.eye(3), np.zeros(3))}
    placement: list[tuple[np.ndarray, np.ndarray]] = []  # joint frame in the parent body
    index = {j.name: k for k, j in enumerate(chain.joints)}
    locked: dict[str, float] = {}
    for link in tree.subtree(base):
        for joint in tree.child_joints.get(link, []):
            R_l, p_l = pose[link]
            if joint.name in index:
                placement.append((R_l @ joint.R, p_l + R_l @ joint.p))
                body_of[joint.child] = index[joint.name]
                pose[joint.child] = (np.eye(3), np.zeros(3))
                continue
            v = locked_value(joint) if joint.movable else 0.0
            if joint.movable:
                locked[joint.name] = v
            R_j, p_j = _joint_transform(joint, v)
            body_of[joint.child] = body_of[link]
            pose[joint.child] = (R_l @ R_j, p_l + R_l @ p_j)
    assert len(placement) == len(chain.joints)
    return body_of, pose, placement, locked


def _link_inertials(doc: UrdfDocument, chain: Chain, body_of: dict[str, int],
                    payload_link: str | None, estimate_inertia: dict[str, Any] | None,
                    repair_inertia: bool, package_dirs: Any
                    ) -> tuple[dict[str, tuple[float, np.ndarray, np.ndarray] | None],
                               dict[str, str], dict[str, Any]]:
    """(inertials, source, repairs): each link's (mass, CoM, inertia) in its own frame
    (checked, maybe repaired, then estimated where missing), where each came from, and the
    repairs made."""
    path, tree, base = doc.path, doc.tree, chain.base
    repairs: dict[str, Any] = {}
    inertials: dict[str, tuple[float, np.ndarray, np.ndarray] | None] = {}
    for link in tree.subtree(base):
        # The base's links are fixed to the world: their inertia plays no part (unchecked).
        k = body_of[link]
        inertials[link] = (None if k < 0 else
                           _inertial(tree.links[link], path, repair_inertia, repairs,
                                     merged=link != chain.joints[k].child))
    source = {link: "urdf" for link, v in inertials.items() if v is not None and v[0] > 0.0}
    for link in repairs:
        source[link] = "repaired"
    if estimate_inertia is not None:
        moving = [x for x in tree.subtree(base) if body_of[x] >= 0 and x != payload_link]
        missing = [x for x in moving if inertials[x] is None or inertials[x][0] == 0.0]
        given = sum(inertials[x][0] for x in moving if x not in missing)  # type: ignore[index]
        estimates, note = estimate_link_inertias(path, tree.links, missing, given,
                                                 estimate_inertia, package_dirs)
        for link, value in estimates.items():
            inertials[link] = value
            source[link] = note
    return inertials, source, repairs


def lock_and_merge(doc: UrdfDocument, chain: Chain, *,
                   estimate_inertia: dict[str, Any] | None = None, repair_inertia: bool = False,
                   package_dirs: Any = None) -> MergedChain:
    """Stage 3: lock every moving joint off the chain, place each link on the body it moves
    with, and merge the links' inertias into their bodies (parallel-axis theorem), the
    payload of a file `write_urdf` wrote apart; refuse a body left without mass."""
    path, tree, tip = doc.path, doc.tree, chain.tip
    body_of, pose, placement, locked = _place_links(doc, chain)
    # The payload of a file write_urdf wrote: a fixed leaf link on the flange.
    payload_joint = tree.parent_joint.get(_PAYLOAD_LINK)
    if (doc.meta and payload_joint is not None and payload_joint.type == "fixed"
            and payload_joint.parent == tip and not tree.child_joints.get(_PAYLOAD_LINK)):
        payload_link = _PAYLOAD_LINK
    else:
        payload_link = None
    inertials, source, repairs = _link_inertials(doc, chain, body_of, payload_link,
                                                 estimate_inertia, repair_inertia, package_dirs)
    payload: Payload | None = None
    if payload_link is not None:
        value = inertials.pop(payload_link)
        if value is not None:  # in the flange frame it hangs from
            j = tree.parent_joint[payload_link]
            payload = Payload(value[0], j.p + j.R @ value[1], j.R @ value[2] @ j.R.T)

    n = len(chain.joints)
    bodies = [_Body() for _ in range(n)]
    members: list[list[str]] = [[] for _ in range(n)]
    for link in tree.subtree(chain.base):
        k = body_of[link]
        if k < 0 or link == payload_link:
            continue
        members[k].append(link)
        value = inertials[link]
        if value is None:
            continue
        mass, com, inertia = value
        R_l, p_l = pose[link]
        if link == chain.joints[k].child:
            bodies[k].add(mass, com, inertia)
        else:
            bodies[k].add(mass, p_l + R_l @ com, R_l @ inertia @ R_l.T)
    placeholders = _check_merged(path, chain, bodies, members, inertials)
    empty = [k for k in range(n) if bodies[k].mass == 0.0]
    if empty:
        listed = "; ".join(f"joint '{chain.joints[k].name}' moves link(s) "
                           + ", ".join(f"'{x}'" for x in members[k]) for k in empty)
        raise _fail(path, f"moving bodies without mass or inertia (a kinematics-only "
                          f"description): {listed}. Give them <inertial>, or pass "
                          "estimate_inertia={'total_mass': kg} (or {'density': kg/m^3}) to "
                          "estimate them from their collision/visual geometry")
    return MergedChain(body_of, pose, placement, locked, bodies, members, payload_link,
                       payload, source, repairs, placeholders)


def _check_merged(path: Path, chain: Chain, bodies: list[_Body], members: list[list[str]],
                  inertials: dict[str, Any]) -> list[str]:
    """Each body with fixed links merged into it physically consistent as a whole (refused
    naming the body and its links); the merged links whose inertia is a placeholder."""
    placeholders = []
    for k, links in enumerate(members):
        fixed = [x for x in links if x != chain.joints[k].child and inertials[x] is not None]
        for x in fixed:
            mass, _com, inertia = inertials[x]
            massless = mass == 0.0 and not np.any(inertia)  # a frame, as URDFs mark tools
            if not massless and mass <= PLACEHOLDER and np.all(np.abs(inertia) <= PLACEHOLDER):
                placeholders.append(x)
        if not fixed:
            continue  # a single link, checked on its own
        problem = check_link_inertia(bodies[k].mass, bodies[k].inertia, "merged inertia")
        if problem is not None:
            listed = ", ".join(f"'{x}'" for x in links)
            raise _fail(path, f"the body moved by joint '{chain.joints[k].name}' (links "
                              f"{listed} merged over fixed joints): {problem}")
    return placeholders


def _joint_limits_and_friction(doc: UrdfDocument, chain: Chain) -> tuple[list, ...]:
    """(position, velocity, torque limits, viscous, coulomb) of each chain joint, from its
    <limit> and <dynamics>."""
    path = doc.path
    limits_pos, vel_limits, tor_limits, viscous, coulomb = [], [], [], [], []
    for joint in chain.joints:
        what = f"joint '{joint.name}'"
        lim = joint.elem.find("limit")
        eff = vel = np.inf
        if lim is not None:
            eff = _float(lim, "effort", f"{what} limit", path, np.inf)
            vel = _float(lim, "velocity", f"{what} limit", path, np.inf)
            for attr, value in (("effort", eff), ("velocity", vel)):
                if value < 0.0:
                    raise _fail(path, f"{what}: limit {attr} must be >= 0, got {value}")
            # Many exporters write 0 for "not given".
            eff = np.inf if eff == 0.0 else eff
            vel = np.inf if vel == 0.0 else vel
        limits_pos.append((joint.lower, joint.upper))
        vel_limits.append(vel)
        tor_limits.append(eff)
        dyn = joint.elem.find("dynamics")
        d = f = 0.0
        if dyn is not None:
            d = _float(dyn, "damping", f"{what} dynamics", path, 0.0)
            f = _float(dyn, "friction", f"{what} dynamics", path, 0.0)
            if not (np.isfinite(d) and np.isfinite(f)) or d < 0.0 or f < 0.0:
                raise _fail(path, f"{what}: dynamics damping and friction must be finite "
                                  f"and >= 0, got {d}, {f}")
        viscous.append(d)
        coulomb.append(f)
    return limits_pos, vel_limits, tor_limits, viscous, coulomb


def _armature(doc: UrdfDocument, chain: Chain) -> list[float]:
    """The metadata's armature, by joint name (a chain chosen with tip=/base= keeps its own
    joints' entries); a plain list (files written before) must match the chain joint for
    joint."""
    path, n = doc.path, len(chain.joints)
    armature = doc.meta.get("armature", {})
    names = [j.name for j in chain.joints]
    if isinstance(armature, dict):
        if not all(isinstance(a, int | float) for a in armature.values()):
            raise _fail(path, f"soacosim comment: armature must map joint names to numbers, "
                              f"got {armature!r}")
        armature = [float(armature.get(name, 0.0)) for name in names]
    elif not isinstance(armature, list) or not all(isinstance(a, int | float)
                                                     for a in armature):
        raise _fail(path, f"soacosim comment: armature must be a list of {n} numbers, got "
                          f"{armature!r}")
    elif len(armature) != n:
        raise _fail(path, f"soacosim comment: armature has {len(armature)} entries, "
                          f"expected {n}")
    return armature


def _load_warnings(doc: UrdfDocument, chain: Chain, merged: MergedChain) -> list[str]:
    """What this load changed or could not use, for `robot info`, `fmu info` and a round
    trip; each inertia repair is also a UserWarning."""
    tree, source = doc.tree, merged.link_inertia_source
    warnings = []
    for j in chain.joints:
        norm = float(np.linalg.norm(j.axis))
        if abs(norm - 1.0) > 1e-9:
            warnings.append(f"joint '{j.name}': axis {j.axis.tolist()} is not a unit vector "
                            f"(norm {norm:.6g}); normalized")
        if j.lower == j.upper:
            warnings.append(f"joint '{j.name}': zero range [{j.lower}, {j.upper}]")
    for link in tree.subtree(chain.base):
        el = tree.links[link]
        if (merged.body_of[link] >= 0 and el.find("inertial") is None and link not in source
                and (el.find("collision") is not None or el.find("visual") is not None)):
            warnings.append(f"link '{link}' has geometry but no <inertial> (kinematics only): "
                            "massless")
    for link, r in merged.repairs.items():
        text = (f"link '{link}': {r['problem']}; replaced by the nearest consistent "
                f"inertia (second-moment Frobenius distance {r['distance']:.3g})")
        warnings.append(text)
        # Points at the caller of Robot.from_urdf: here, check_chain, read_urdf, from_urdf.
        _warnings.warn(f"{doc.path}: {text}", UserWarning, stacklevel=5)
    for link in merged.placeholders:
        text = (f"link '{link}': placeholder inertia (mass and every entry <= "
                f"{PLACEHOLDER:g}); merged into its body, which is checked instead")
        warnings.append(text)
        _warnings.warn(f"{doc.path}: {text}", UserWarning, stacklevel=5)
    for link in sorted(x for x, v in source.items() if v.startswith("estimated")):
        warnings.append(f"link '{link}': inertia {source[link]}")
    return warnings


def check_chain(doc: UrdfDocument, chain: Chain, merged: MergedChain) -> ChainData:
    """Stage 4: read and check what the joints carry besides their geometry (limits,
    friction, the metadata's armature and gravity) and collect the load's warnings."""
    limits = _joint_limits_and_friction(doc, chain)
    armature = _armature(doc, chain)
    gravity = doc.meta.get("gravity", (0.0, 0.0, -9.81))
    if not isinstance(gravity, list | tuple) or len(gravity) != 3:
        raise _fail(doc.path, f"soacosim comment: gravity must be 3 numbers, got {gravity!r}")
    provenance = doc.meta.get("provenance")
    if provenance is None:
        provenance = {"source": f"URDF {doc.path.name}"}
    warnings = _load_warnings(doc, chain, merged)
    return ChainData(*limits, armature, gravity, provenance, warnings)


def build_robot(cls: type[Robot], doc: UrdfDocument, chain: Chain, merged: MergedChain,
                data: ChainData, package_dirs: Any = None) -> Robot:
    """Stage 5: the `cls` (Robot) of the merged chain, with its frames, load report
    (a file `write_urdf` wrote gives back its own locks, inertia sources and repairs) and
    visuals."""
    path, tree, meta, n = doc.path, doc.tree, doc.meta, len(chain.joints)
    subtree = tree.subtree(chain.base)
    loaded = {"urdf": str(path), "base": chain.base, "tip": chain.tip,
              "lock": dict(sorted(merged.locked.items())), "warnings": data.warnings}
    frames = {link: (merged.body_of[link], *merged.pose[link]) for link in subtree
              if link != merged.payload_link}
    source = merged.link_inertia_source
    inertia_source = [
        "+".join(sorted({source[x] for x in merged.members[k] if x in source})) or "urdf"
        for k in range(n)
    ]
    if meta.get("inertia_source") and len(meta["inertia_source"]) == n:
        inertia_source = list(meta["inertia_source"])
    locked = merged.locked
    if meta.get("locked") is not None:
        locked = {str(k): float(v) for k, v in meta["locked"].items()}
    repairs = merged.repairs
    if meta.get("inertia_repairs") is not None:
        repairs = meta["inertia_repairs"]
    materials = _materials(doc.root, path)
    visuals = [_visual(el, link, merged.body_of[link], *merged.pose[link], materials, path,
                       package_dirs)
               for link in subtree if link != merged.payload_link
               for el in tree.links[link].findall("visual")]
    R_tip, p_tip = merged.pose[chain.tip]
    bodies, joints = merged.bodies, chain.joints
    return cls(
        name=doc.root.get("name", path.stem),
        link_names=[j.child for j in joints],
        joint_names=[j.name for j in joints],
        joint_types=[_MOVABLE[j.type] for j in joints],
        joint_origin=[pl[1] for pl in merged.placement],
        joint_rotation=[pl[0] for pl in merged.placement],
        axis=[j.axis for j in joints],
        mass=[b.mass for b in bodies],
        com=[b.com for b in bodies],
        inertia=[b.inertia for b in bodies],
        tip_origin=p_tip,
        tip_rotation=R_tip,
        tip_name=chain.tip,
        gravity=data.gravity,
        payload=merged.payload,
        viscous=data.viscous,
        coulomb=data.coulomb,
        armature=data.armature,
        position_limits=data.position_limits,
        velocity_limits=data.velocity_limits,
        torque_limits=data.torque_limits,
        provenance=data.provenance,
        frames=frames,
        locked=locked,
        inertia_source=inertia_source,
        inertia_repairs=repairs,
        loaded=loaded,
        visuals=VisualModel(visuals, package_dirs=package_dirs),
    )


def read_urdf(cls: type[Robot], path: Path, *, base: str | None = None, tip: str | None = None,
              lock: dict[str, Any] | None = None, estimate_inertia: dict[str, Any] | None = None,
              repair_inertia: bool = False, package_dirs: Any = None) -> Robot:
    """A `cls` (Robot) from a URDF file; see the module docstring and Robot.from_urdf."""
    doc = parse_urdf(Path(path), lock)
    chain = select_chain(doc, base, tip)
    merged = lock_and_merge(doc, chain, estimate_inertia=estimate_inertia,
                            repair_inertia=repair_inertia, package_dirs=package_dirs)
    data = check_chain(doc, chain, merged)
    return build_robot(cls, doc, chain, merged, data, package_dirs)


def from_urdf(cls: type[Robot], path: str | Path, *, base: str | None = None,
              tip: str | None = None, lock: dict[str, float] | None = None,
              estimate_inertia: dict[str, float] | None = None, repair_inertia: bool = False,
              package_dirs: Any = None, tip_link: str | None = None) -> Robot:
    """The serial chain from `base` (default: the root link) to `tip` of a URDF tree.

    Fixed joints and locked moving joints off the chain merge their links into the body
    they hang from (the links stay named frames); `lock` gives joint values (default 0
    clipped into range; mimic joints follow their leader). Without `tip` the chain ends
    where the moving joints do and the flange is `tool0` if present (REP-199).
    `estimate_inertia={"total_mass": kg}` or `{"density": kg/m^3}` estimates links
    without inertia from their geometry (meshes' `package://` through `package_dirs`);
    `repair_inertia=True` replaces non-physical link inertias by the nearest consistent
    ones (plant/inertia.py). `tip_link` is the former name of `tip`. See plant/urdf.py.
    (This is `Robot.from_urdf`: plant/__init__.py makes it a classmethod of Robot.)
    """
    if tip_link is not None:
        if tip is not None and tip != tip_link:
            raise ValueError("pass tip= or tip_link= (its former name), not both")
        tip = tip_link
    return read_urdf(cls, Path(path), base=base, tip=tip, lock=lock,
                     estimate_inertia=estimate_inertia, repair_inertia=repair_inertia,
                     package_dirs=package_dirs)


# ---------------------------------------------------------------------- writing
def _num(x: float) -> str:
    x = float(x)
    if np.isinf(x):
        x = float(np.sign(x)) * _BIG
    return repr(x + 0.0)  # + 0.0 turns -0.0 into 0.0


def _vec(v: Any) -> str:
    return " ".join(_num(x) for x in v)


def _add_inertial(link: ET.Element, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    el = ET.SubElement(link, "inertial")
    ET.SubElement(el, "origin", xyz=_vec(com), rpy="0.0 0.0 0.0")
    ET.SubElement(el, "mass", value=_num(mass))
    ET.SubElement(el, "inertia", ixx=_num(inertia[0, 0]), ixy=_num(inertia[0, 1]),
                  ixz=_num(inertia[0, 2]), iyy=_num(inertia[1, 1]), iyz=_num(inertia[1, 2]),
                  izz=_num(inertia[2, 2]))


def _add_joint(root: ET.Element, name: str, jtype: str, parent: str, child: str,
               R: np.ndarray, p: np.ndarray) -> ET.Element:
    el = ET.SubElement(root, "joint", name=name, type=jtype)
    ET.SubElement(el, "parent", link=parent)
    ET.SubElement(el, "child", link=child)
    ET.SubElement(el, "origin", xyz=_vec(p), rpy=_vec(rpy_from_rotation(R)))
    return el


def _unique(name: str, taken: set[str]) -> str:
    out, i = name, 1
    while out in taken:
        out, i = f"{name}_{i}", i + 1
    taken.add(out)
    return out


def write_urdf(robot: Robot, path: Path) -> Path:
    """Write `robot` as URDF (see the module docstring); returns the path. The robot's
    frames become massless links on fixed joints; locked joints are not written (their
    links are frames)."""
    path = Path(path)
    n = robot.dof
    link_names = robot.link_names
    tip_name = robot.tip_name
    frames = robot.frame_placements
    if _PAYLOAD_LINK in frames:
        raise ValueError(f"link name '{_PAYLOAD_LINK}' is reserved for the payload in URDF "
                         "output")
    R_tip, p_tip = robot.tip_frame
    # The flange is the last body's own frame (no link of its own), or a link on it.
    tip_is_body = (tip_name == link_names[-1] and np.array_equal(R_tip, np.eye(3))
                   and not np.any(p_tip))
    taken = set(frames) | {_PAYLOAD_LINK} | set(robot.joint_names)
    if tip_name in link_names and not tip_is_body:
        tip_name = _unique(_FLANGE_LINK, taken)
    taken.add(tip_name)
    root = ET.Element("robot", name=robot.name)
    meta = {
        "gravity": [float(g) for g in robot.gravity],
        "armature": {name: float(a) for name, a in zip(robot.joint_names, robot.armature,
                                                       strict=True)},
        "provenance": robot.provenance,
        "tip": tip_name,
        "locked": robot.locked,
        "inertia_source": robot.inertia_source,
        "inertia_repairs": robot.inertia_repairs,
    }
    # "--" may not appear in an XML comment; outside JSON strings it never does.
    text = json.dumps(meta).replace("--", "-\\u002d")
    root.append(ET.Comment(f" {_META} {text} "))
    # The base link: the robot's base frame (identity in the base) if it has one.
    base = next((name for name, (k, R, p) in frames.items()
                 if k < 0 and np.array_equal(R, np.eye(3)) and not np.any(p)), None)
    if base is None:
        base = _unique("base_link", taken)
    ET.SubElement(root, "link", name=base)
    limits = robot.joint_limits
    viscous, coulomb = robot.friction
    parent = base
    for k in range(n):
        info = robot.link(k)
        link = ET.SubElement(root, "link", name=info["name"])
        _add_inertial(link, info["mass"], info["com"], info["inertia"])
        lo, hi = limits.position[k]
        if info["type"] == REVOLUTE:
            jtype = "continuous" if np.isinf(lo) and np.isinf(hi) else "revolute"
        else:
            jtype = "prismatic"
        el = _add_joint(root, info["joint"], jtype, parent, info["name"], info["rotation"],
                        info["origin"])
        ET.SubElement(el, "axis", xyz=_vec(info["axis"]))
        attrs = {} if jtype == "continuous" else {"lower": _num(lo), "upper": _num(hi)}
        attrs.update(effort=_num(limits.torque[k]), velocity=_num(limits.velocity[k]))
        ET.SubElement(el, "limit", attrs)
        ET.SubElement(el, "dynamics", damping=_num(viscous[k]), friction=_num(coulomb[k]))
        parent = info["name"]
    body_link = [base, *link_names]
    for name, (k, R, p) in frames.items():
        if name in link_names or name == base or name == tip_name:
            continue
        ET.SubElement(root, "link", name=name)
        _add_joint(root, _unique(f"{name}_joint", taken), "fixed", body_link[k + 1], name, R, p)
    if not tip_is_body:
        ET.SubElement(root, "link", name=tip_name)
        _add_joint(root, _unique(f"{tip_name}_joint", taken), "fixed", link_names[-1],
                   tip_name, R_tip, p_tip)
    pay = robot.payload
    if pay.mass > 0.0:
        link = ET.SubElement(root, "link", name=_PAYLOAD_LINK)
        _add_inertial(link, pay.mass, pay.com, pay.inertia)
        _add_joint(root, _unique("payload_joint", taken), "fixed", tip_name, _PAYLOAD_LINK,
                   np.eye(3), np.zeros(3))
    ET.indent(root, space="  ")
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path
