"""Rigid-body inertia: the physical-consistency check, the nearest consistent inertia, and
estimates from link geometry (boxes, cylinders, spheres, meshes) for kinematics-only URDFs.

Consistency. The inertia I about the CoM of a body of mass m > 0 is physical exactly when the
second-moment matrix of its mass distribution, Sigma = integral r r^T dm = tr(I)/2 * 1 - I, is
positive semi-definite (Wensing, Kim & Slotine, "Linear matrix inequalities for physically
consistent inertial parameter identification", IEEE RA-L 2018). In principal moments
I1 <= I2 <= I3 that is I1 >= 0 plus the triangle inequality I1 + I2 >= I3. A point mass
(I = 0) is consistent; a massless link must have I = 0.

Nearest consistent inertia (`nearest_consistent`): the same mass and CoM, and the inertia
whose Sigma is nearest to the given one in the Frobenius norm, ||Sigma' - Sigma||_F: Sigma's
negative eigenvalues set to zero, eigenvectors kept (Higham 1988, the nearest positive
semi-definite matrix), then I' = tr(Sigma') * 1 - Sigma'.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .spatial import parallel_axis, rotation_rpy

TRIANGLE_TOL = 1e-9  # relative to the largest principal moment
# Plus an absolute 1e-18 kg m^2 (1 g at 30 um): exporters write point masses with rounding
# noise such as ixz = 2.4e-35 (iCub's head), an indefinite matrix of no physical size.
INERTIA_ATOL = 1e-18
_NAMES = ("ixx", "iyy", "izz")


def check_link_inertia(mass: float, inertia: np.ndarray, label: str = "inertia") -> str | None:
    """None when (mass, inertia about the CoM) is physical, else what is wrong, naming the
    field (`label` ixx, ...) where one entry is to blame."""
    if not np.isfinite(mass) or mass < 0.0:
        return f"mass must be finite and >= 0, got {mass}"
    if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-12):
        return f"inertia is not symmetric: {inertia.tolist()}"
    if mass == 0.0:
        if np.any(np.abs(inertia) > 0.0):
            return "a massless link must have zero inertia"
        return None
    moments = np.linalg.eigvalsh(inertia)
    tol = TRIANGLE_TOL * max(moments[-1], 0.0) + INERTIA_ATOL
    for i, name in enumerate(_NAMES):
        if inertia[i, i] < -tol:
            return f"{label} {name} = {inertia[i, i]} is negative"
    if moments[0] < -tol:
        return (f"{label} is not positive semi-definite (principal moments "
                f"{moments.tolist()})")
    if moments[0] + moments[1] < moments[2] - tol:
        return (f"{label} violates the triangle inequality I1 + I2 >= I3 (principal moments "
                f"{moments.tolist()})")
    return None


def nearest_consistent(inertia: np.ndarray) -> tuple[np.ndarray, float]:
    """(I', d): the consistent inertia nearest to `inertia` in the Frobenius norm of the
    second-moment matrix (module docstring), and that distance d = ||Sigma' - Sigma||_F."""
    inertia = 0.5 * (inertia + inertia.T)
    sigma = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    w, v = np.linalg.eigh(sigma)
    fixed = (v * np.maximum(w, 0.0)) @ v.T
    fixed = 0.5 * (fixed + fixed.T)
    distance = float(np.linalg.norm(fixed - sigma))
    return np.trace(fixed) * np.eye(3) - fixed, distance


# ---------------------------------------------------------------------- geometry
def box(size: Any) -> tuple[float, np.ndarray]:
    """(volume, inertia about the centre at unit density) of a box with edges `size`."""
    a, b, c = (float(x) for x in size)
    v = a * b * c
    return v, v / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])


def cylinder(radius: float, length: float) -> tuple[float, np.ndarray]:
    """A solid cylinder along z (URDF's convention), unit density."""
    v = math.pi * radius**2 * length
    side = v * (3.0 * radius**2 + length**2) / 12.0
    return v, np.diag([side, side, v * radius**2 / 2.0])


def sphere(radius: float) -> tuple[float, np.ndarray]:
    v = 4.0 / 3.0 * math.pi * radius**3
    return v, np.eye(3) * 0.4 * v * radius**2


def _ros_package_roots() -> list[Path]:
    """Folders that hold ROS packages by environment: ROS_PACKAGE_PATH (ROS 1) entries, and
    each AMENT_PREFIX_PATH (ROS 2) prefix's share/ folder."""
    roots = [Path(d) for d in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if d]
    roots += [Path(d) / "share" for d in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
              if d]
    return roots


class MeshOutside(ValueError):
    """A mesh name that points outside the robot's own package and `package_dirs`: never
    read (a URDF must not pull in files from elsewhere on the machine)."""


def package_root(urdf: Path) -> Path:
    """The robot's own folder tree: the nearest folder above the URDF that holds a ROS
    `package.xml` (its package), else the URDF's folder."""
    here = urdf.resolve().parent
    for d in (here, *here.parents):
        if (d / "package.xml").is_file():
            return d
    return here


def _inside(p: Path, root: Path) -> bool:
    return p.resolve().is_relative_to(root.resolve())


def resolve_mesh(filename: str, urdf: Path, package_dirs: Any) -> Path:
    """The file a URDF mesh name points to: `package://pkg/rest` is looked up as
    DIR/pkg/rest or DIR/rest (DIR named pkg) in each of `package_dirs`, then in the folders
    that contain the URDF (a ROS package holds its own meshes), then in ROS_PACKAGE_PATH's
    folders (and AMENT_PREFIX_PATH's share/); `file://` and relative names are relative to
    the URDF's folder. Only files inside the robot's own tree (`package_root`), a package
    found that way, or `package_dirs` are read: any other (`../` out of the package, an
    absolute path elsewhere, `package://../`) is a MeshOutside error naming it."""
    dirs = [Path(d) for d in ([package_dirs] if isinstance(package_dirs, str | Path)
                              else list(package_dirs or []))]
    if filename.startswith("package://"):
        # "package:///pkg/rest" (an empty host, as some packages write it) is pkg/rest.
        pkg, _, rest = filename[len("package://"):].lstrip("/").partition("/")
        if pkg in ("", ".", "..") or "\\" in pkg:
            raise MeshOutside(f"mesh {filename!r}: {pkg!r} is not a package name; not read")
        tried = []
        own, above, ros = package_root(urdf), list(urdf.resolve().parents), _ros_package_roots()
        for d in dirs + above + ros:
            for root in (d / pkg, d if d.name == pkg else None):
                if root is None:
                    continue
                cand = root / rest
                tried.append(str(cand))
                if cand.is_file():
                    # A package above the URDF counts only when it is the URDF's own.
                    if d in above and d not in dirs and d not in ros and not (
                            _inside(urdf, root) or _inside(root, own)):
                        continue
                    if not _inside(cand, root):
                        raise MeshOutside(f"mesh {filename!r}: {cand.resolve()} is outside "
                                          f"the package {root}; not read")
                    return cand
        raise ValueError(f"mesh {filename!r}: not found in package_dirs {[str(d) for d in dirs]}"
                         f", the URDF's folders or ROS_PACKAGE_PATH (tried {tried}); pass "
                         f"package_dirs=[folder that holds '{pkg}']")
    name = filename[len("file://"):] if filename.startswith("file://") else filename
    p = Path(name)
    if not p.is_absolute():
        p = urdf.parent / p
    own = package_root(urdf)
    if not (_inside(p, own) or any(_inside(p, d) for d in dirs)):
        raise MeshOutside(f"mesh {filename!r}: {p.resolve()} is outside the robot's folder "
                          f"{own} and package_dirs; not read (put it inside, or pass "
                          "package_dirs=[its folder])")
    if not p.is_file():
        raise ValueError(f"mesh {filename!r}: file {p} not found")
    return p


def mesh(file: Path, scale: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, str]:
    """(volume, centroid, inertia about the centroid at unit density, note) of a mesh file;
    a mesh that does not enclose a volume is replaced by its convex hull (said in the note)."""
    try:
        import trimesh
    except ImportError:  # pragma: no cover - trimesh is a dependency
        raise ValueError("estimating inertia from meshes needs trimesh (pip install trimesh)"
                         ) from None
    try:
        m = trimesh.load(str(file), force="mesh")
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise ValueError(f"mesh {file}: cannot read ({exc})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise ValueError(f"mesh {file}: no triangles")
    if not np.allclose(scale, 1.0):
        m.apply_transform(np.diag([*scale, 1.0]))
    note = "mesh"
    if not m.is_volume:
        m = m.convex_hull
        note = "mesh convex hull"
    m.density = 1.0
    return float(m.volume), np.array(m.center_mass), np.array(m.moment_inertia), note


def _geometry(elem: ET_Element, link: str, urdf: Path, package_dirs: Any
              ) -> tuple[float, np.ndarray, np.ndarray, str]:
    """(volume, centroid, unit-density inertia about it, note), in the link frame, of one
    <collision> or <visual> element."""

    def floats(text: str | None, count: int, what: str) -> np.ndarray:
        try:
            values = np.array([float(x) for x in (text or "").split()])
        except ValueError:
            values = np.zeros(0)
        if values.shape != (count,) or not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError(f"{urdf}: link '{link}' {what}: {text!r} is not {count} "
                             "non-negative numbers")
        return values

    origin = elem.find("origin")
    R, p = np.eye(3), np.zeros(3)
    if origin is not None:
        p = np.array([float(x) for x in origin.get("xyz", "0 0 0").split()])
        R = rotation_rpy([float(x) for x in origin.get("rpy", "0 0 0").split()])
    geom = elem.find("geometry")
    shape = None if geom is None or len(geom) == 0 else geom[0]
    if shape is None:
        raise ValueError(f"{urdf}: link '{link}' <{elem.tag}> has no <geometry>")
    c = np.zeros(3)
    if shape.tag == "box":
        v, J = box(floats(shape.get("size"), 3, "box size"))
    elif shape.tag == "cylinder":
        v, J = cylinder(floats(shape.get("radius"), 1, "cylinder radius")[0],
                        floats(shape.get("length"), 1, "cylinder length")[0])
    elif shape.tag == "sphere":
        v, J = sphere(floats(shape.get("radius"), 1, "sphere radius")[0])
    elif shape.tag == "mesh":
        scale = floats(shape.get("scale", "1 1 1"), 3, "mesh scale")
        try:
            file = resolve_mesh(shape.get("filename", ""), urdf, package_dirs)
            v, c, J, note = mesh(file, scale)
        except ValueError as exc:
            raise ValueError(f"{urdf}: link '{link}': {exc}") from None
        return v, p + R @ c, R @ J @ R.T, note
    else:
        raise ValueError(f"{urdf}: link '{link}': geometry <{shape.tag}> is not one of box, "
                         "cylinder, sphere, mesh")
    return v, p + R @ c, R @ J @ R.T, shape.tag


ET_Element = Any  # xml.etree.ElementTree.Element (kept loose: any element-like object)


def estimate_link_inertias(urdf: Path, links: dict[str, Any], names: list[str],
                           given_mass: float, how: dict[str, Any], package_dirs: Any
                           ) -> tuple[dict[str, tuple[float, np.ndarray, np.ndarray]], str]:
    """Mass, CoM and inertia of each link in `names` that has geometry (its <collision>
    elements, else its <visual> ones), one uniform density for all: `how` is
    {"density": kg/m^3} or {"total_mass": kg}, the mass of every moving link together, those
    the file gives (`given_mass`) included. Returns the estimates and the source note."""
    if not isinstance(how, dict) or set(how) - {"density", "total_mass"} or len(how) != 1:
        raise ValueError(f"estimate_inertia must be {{'total_mass': kg}} or "
                         f"{{'density': kg/m^3}}, got {how!r}")
    (key, value), = how.items()
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"estimate_inertia {key} must be a number, got {value!r}") from None
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"estimate_inertia {key} must be finite and > 0, got {value}")
    shapes: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}
    kinds: set[str] = set()
    for name in names:
        link = links[name]
        elems = link.findall("collision") or link.findall("visual")
        if not elems:
            continue
        kinds.add(elems[0].tag)
        vol, first, second = 0.0, np.zeros(3), np.zeros((3, 3))
        parts = [_geometry(e, name, urdf, package_dirs) for e in elems]
        for v, c, _, note in parts:
            vol += v
            first += v * c
            kinds.add(note)
        if vol <= 0.0:
            continue
        com = first / vol
        for v, c, J, _ in parts:  # parallel-axis theorem to the link's centroid
            second += J + parallel_axis(v, c - com)
        shapes[name] = (vol, com, second)
    volume = sum(s[0] for s in shapes.values())
    if key == "density":
        density = value
    else:
        if volume <= 0.0:
            raise ValueError(f"{urdf}: estimate_inertia: links {names} have no collision or "
                             "visual geometry to estimate from")
        if value <= given_mass:
            raise ValueError(f"{urdf}: estimate_inertia total_mass {value} kg is not more than "
                             f"the {given_mass} kg the file gives the other moving links")
        density = (value - given_mass) / volume
    note = (f"estimated ({', '.join(sorted(kinds))} geometry, uniform density "
            f"{density:.6g} kg/m^3)")
    return {name: (density * v, c, density * J) for name, (v, c, J) in shapes.items()}, note
