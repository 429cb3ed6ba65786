"""URDF reading and writing for serial chains (xml.etree only).

Reading maps a URDF kinematic tree that is a single chain onto `Robot`:
- revolute, continuous (a revolute without position limits) and prismatic joints become
  the robot's joints; the child link of each is the body that joint moves;
- a fixed joint merges its child link's inertia into the body it hangs from, and its
  transform is composed into whatever comes next (the next joint's origin, or the flange);
- links before the first movable joint are the base: fixed to the world, their
  transforms prefix the first joint's origin and their inertia plays no part;
- a revolute or prismatic joint without `<limit>` is read as unlimited (urdfdom would
  reject the file); `write_urdf` writes an unlimited revolute joint as `continuous`;
- mimic, planar and floating joints and branched trees are errors that name the joint;
- the flange (tip frame) is `tip_link` if given, else the last link of the chain; a
  fixed link named "payload" at the very end of the chain, hanging from the flange, is
  read back as the robot's payload (the layout `write_urdf` produces).

URDF has no gravity, armature or infinity. `write_urdf` stores gravity, armature and
provenance as JSON in a `<!-- soacosim: {...} -->` comment that `read_urdf` reads back;
an infinite limit is written as +-DBL_MAX (urdfdom, Pinocchio's parser, rejects "inf"),
and read back as infinite. Floats are written with `repr`, so a round trip is exact up
to the rpy <-> rotation conversion (~1e-16).
"""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .robot import PRISMATIC, REVOLUTE, Payload, check_inertia, rotation_rpy, rpy_from_rotation

if TYPE_CHECKING:
    from .robot import Robot

_MOVABLE = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}
_UNSUPPORTED = {"floating", "planar"}
_BIG = sys.float_info.max  # stands for an infinite limit
_META = "soacosim:"
_PAYLOAD_LINK = "payload"
_FLANGE_LINK = "flange"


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

        def shift(m: float, d: np.ndarray) -> np.ndarray:  # parallel-axis theorem
            return m * (d @ d * np.eye(3) - np.outer(d, d))

        self.inertia = (self.inertia + shift(self.mass, self.com - c) + inertia
                        + shift(mass, com - c))
        self.mass, self.com = total, c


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


def _inertial(link: ET.Element, path: Path) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, CoM, inertia about the CoM) of a link in its own frame."""
    name = link.get("name")
    what = f"link '{name}'"
    inertial = link.find("inertial")
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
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
    check_inertia(mass, inertia, f"{path}: {what}")
    if not np.array_equal(R, np.eye(3)):
        inertia = R @ inertia @ R.T
    return mass, com, inertia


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


def _chain(root: ET.Element, path: Path) -> tuple[dict[str, ET.Element], list[ET.Element], str]:
    """Links by name, the joints from the root link outwards, and the root link's name."""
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
    child_of: dict[str, ET.Element] = {}
    children: dict[str, ET.Element] = {}
    seen: set[str] = set()
    for joint in root.findall("joint"):
        name = joint.get("name")
        if not name:
            raise _fail(path, "a <joint> has no name")
        if name in seen:
            raise _fail(path, f"joint '{name}' is defined twice")
        seen.add(name)
        jtype = joint.get("type")
        if jtype in _UNSUPPORTED:
            raise _fail(path, f"joint '{name}': {jtype} joints are not supported "
                              "(serial chains on a fixed base only)")
        if jtype not in _MOVABLE and jtype != "fixed":
            raise _fail(path, f"joint '{name}': unknown joint type {jtype!r}")
        if joint.find("mimic") is not None:
            raise _fail(path, f"joint '{name}': mimic joints are not supported (every joint "
                              "is an independent coordinate here)")
        ends = []
        for tag in ("parent", "child"):
            el = joint.find(tag)
            link_name = None if el is None else el.get("link")
            if not link_name:
                raise _fail(path, f"joint '{name}': no <{tag} link=...>")
            if link_name not in links:
                raise _fail(path, f"joint '{name}': {tag} link '{link_name}' is not defined")
            ends.append(link_name)
        parent, child = ends
        if child in child_of:
            raise _fail(path, f"link '{child}' is the child of two joints, "
                              f"'{child_of[child].get('name')}' and '{name}'")
        if parent in children:
            raise _fail(path, f"link '{parent}' has two child joints, "
                              f"'{children[parent].get('name')}' and '{name}': "
                              "a branched tree, not a serial chain")
        child_of[child] = joint
        children[parent] = joint
    roots = [name for name in links if name not in child_of]
    if len(roots) != 1:
        raise _fail(path, f"expected one root link, found {len(roots)}: {roots}")
    order: list[ET.Element] = []
    link = roots[0]
    while link in children:
        joint = children[link]
        order.append(joint)
        link = joint.find("child").get("link")  # type: ignore[union-attr]
    if len(order) + 1 != len(links):
        reached = {roots[0]} | {j.find("child").get("link") for j in order}  # type: ignore
        raise _fail(path, f"links {sorted(set(links) - reached)} are not connected to the "
                          f"chain from root link '{roots[0]}'")
    return links, order, roots[0]


def read_urdf(cls: type[Robot], path: Path, tip_link: str | None = None) -> Robot:
    """A `cls` (Robot) from a serial-chain URDF file; see the module docstring."""
    path = Path(path)
    root = _parse(path)
    meta = _metadata(root, path)
    links, joints, root_link = _chain(root, path)
    movable = [k for k, j in enumerate(joints) if j.get("type") in _MOVABLE]
    if not movable:
        raise _fail(path, "no movable (revolute, continuous or prismatic) joint")
    last = movable[-1]
    chain_links = [root_link] + [j.find("child").get("link") for j in joints]  # type: ignore
    if tip_link is not None:
        if tip_link not in chain_links:
            raise _fail(path, f"tip_link '{tip_link}' is not a link of the chain")
        if chain_links.index(tip_link) < last + 1:
            raise _fail(path, f"tip_link '{tip_link}' comes before the last movable joint "
                              f"'{joints[last].get('name')}'")
    # A trailing fixed link "payload" hanging from the flange is the robot's payload.
    payload_joint = None
    if (len(joints) > last + 1 and chain_links[-1] == _PAYLOAD_LINK
            and tip_link in (None, chain_links[-2])):
        payload_joint = len(joints) - 1
        tip_link = chain_links[-2]
    if tip_link is None:
        tip_link = chain_links[-1]

    names: list[str] = []
    link_names: list[str] = []
    types: list[str] = []
    origins: list[np.ndarray] = []
    rotations: list[np.ndarray] = []
    axes: list[np.ndarray] = []
    bodies: list[_Body] = []
    pos_limits: list[tuple[float, float]] = []
    vel_limits: list[float] = []
    tor_limits: list[float] = []
    viscous: list[float] = []
    coulomb: list[float] = []
    # Transform from the current body frame (the base frame before the first joint) to
    # the current link's frame, composed over the fixed joints passed since.
    R_acc, p_acc = np.eye(3), np.zeros(3)
    tip = (np.eye(3), np.zeros(3)) if tip_link == chain_links[last + 1] else None
    payload: Payload | None = None
    for k, joint in enumerate(joints):
        name = joint.get("name")
        what = f"joint '{name}'"
        jtype = joint.get("type")
        R_j, p_j = _origin(joint.find("origin"), what, path)
        child = chain_links[k + 1]
        mass, com, inertia = _inertial(links[child], path)
        R_c = R_acc @ R_j  # child link frame (at zero joint value) in the body frame
        p_c = p_acc + R_acc @ p_j
        if jtype == "fixed":
            if k == payload_joint:
                payload = Payload(mass, p_j + R_j @ com, R_j @ inertia @ R_j.T)
                continue
            R_acc, p_acc = R_c, p_c
            if bodies:
                bodies[-1].add(mass, p_c + R_c @ com, R_c @ inertia @ R_c.T)
            if child == tip_link:
                tip = (R_acc, p_acc)
            continue
        axis_el = joint.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else "1 0 0", 3,
                       f"{what} axis", path)
        if np.linalg.norm(axis) < 1e-12:
            raise _fail(path, f"{what}: axis has zero length")
        names.append(name)  # type: ignore[arg-type]
        link_names.append(child)
        types.append(_MOVABLE[jtype])  # type: ignore[index]
        rotations.append(R_c)
        origins.append(p_c)
        axes.append(axis)
        body = _Body()
        body.add(mass, com, inertia)
        bodies.append(body)
        R_acc, p_acc = np.eye(3), np.zeros(3)
        lim = joint.find("limit")
        lo, hi, eff, vel = -np.inf, np.inf, np.inf, np.inf
        if lim is not None:
            if jtype != "continuous":
                # URDF's default for a missing lower/upper is 0.
                lo = _float(lim, "lower", f"{what} limit", path, 0.0)
                hi = _float(lim, "upper", f"{what} limit", path, 0.0)
            eff = _float(lim, "effort", f"{what} limit", path, np.inf)
            vel = _float(lim, "velocity", f"{what} limit", path, np.inf)
            for attr, value in (("effort", eff), ("velocity", vel)):
                if value < 0.0:
                    raise _fail(path, f"{what}: limit {attr} must be >= 0, got {value}")
            # Many exporters write 0 for "not given".
            eff = np.inf if eff == 0.0 else eff
            vel = np.inf if vel == 0.0 else vel
            if lo > hi:
                raise _fail(path, f"{what}: limit lower {lo} is above upper {hi}")
        pos_limits.append((lo, hi))
        vel_limits.append(vel)
        tor_limits.append(eff)
        dyn = joint.find("dynamics")
        d = f = 0.0
        if dyn is not None:
            d = _float(dyn, "damping", f"{what} dynamics", path, 0.0)
            f = _float(dyn, "friction", f"{what} dynamics", path, 0.0)
            if not (np.isfinite(d) and np.isfinite(f)) or d < 0.0 or f < 0.0:
                raise _fail(path, f"{what}: dynamics damping and friction must be finite "
                                  f"and >= 0, got {d}, {f}")
        viscous.append(d)
        coulomb.append(f)
    assert tip is not None
    n = len(names)
    armature = meta.get("armature", [0.0] * n)
    if not isinstance(armature, list) or not all(isinstance(a, int | float) for a in armature):
        raise _fail(path, f"soacosim comment: armature must be a list of {n} numbers, got "
                          f"{armature!r}")
    gravity = meta.get("gravity", (0.0, 0.0, -9.81))
    if not isinstance(gravity, list | tuple) or len(gravity) != 3:
        raise _fail(path, f"soacosim comment: gravity must be 3 numbers, got {gravity!r}")
    if len(armature) != n:
        raise _fail(path, f"soacosim comment: armature has {len(armature)} entries, "
                          f"expected {n}")
    provenance = meta.get("provenance")
    if provenance is None:
        provenance = {"source": f"URDF {path.name}"}
    return cls(
        name=root.get("name", path.stem),
        link_names=link_names,
        joint_names=names,
        joint_types=types,
        joint_origin=origins,
        joint_rotation=rotations,
        axis=axes,
        mass=[b.mass for b in bodies],
        com=[b.com for b in bodies],
        inertia=[b.inertia for b in bodies],
        tip_origin=tip[1],
        tip_rotation=tip[0],
        gravity=gravity,
        payload=payload,
        viscous=viscous,
        coulomb=coulomb,
        armature=armature,
        position_limits=pos_limits,
        velocity_limits=vel_limits,
        torque_limits=tor_limits,
        provenance=provenance,
    )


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
    """Write `robot` as URDF (see the module docstring); returns the path."""
    path = Path(path)
    n = robot.dof
    link_names = robot.link_names
    if _PAYLOAD_LINK in link_names or _FLANGE_LINK in link_names:
        raise ValueError(f"link names '{_FLANGE_LINK}' and '{_PAYLOAD_LINK}' are reserved "
                         "for the flange and payload in URDF output")
    taken = set(link_names) | {_PAYLOAD_LINK, _FLANGE_LINK} | set(robot.joint_names)
    root = ET.Element("robot", name=robot.name)
    meta = {
        "gravity": [float(g) for g in robot.gravity],
        "armature": [float(a) for a in robot.armature],
        "provenance": robot.provenance,
    }
    # "--" may not appear in an XML comment; outside JSON strings it never does.
    text = json.dumps(meta).replace("--", "-\\u002d")
    root.append(ET.Comment(f" {_META} {text} "))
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
    R_tip, p_tip = robot.tip_frame
    ET.SubElement(root, "link", name=_FLANGE_LINK)
    _add_joint(root, _unique("flange_joint", taken), "fixed", parent, _FLANGE_LINK, R_tip, p_tip)
    pay = robot.payload
    if pay.mass > 0.0:
        link = ET.SubElement(root, "link", name=_PAYLOAD_LINK)
        _add_inertial(link, pay.mass, pay.com, pay.inertia)
        _add_joint(root, _unique("payload_joint", taken), "fixed", _FLANGE_LINK, _PAYLOAD_LINK,
                   np.eye(3), np.zeros(3))
    ET.indent(root, space="  ")
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path
