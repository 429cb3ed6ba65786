"""The FMU's variable table: the one place both the C++ FMU and modelDescription.xml read.

Every FMI variable belongs to a *group* (one row of `GROUPS`). A group is a flat array
of doubles in the C++ instance state (fmu/cpp/model.hpp); its value references are
`group.id * VR_BLOCK + flat_index`, so a value reference decodes without a lookup
table and the layout does not depend on the robot. `header()` writes the C++ view of
the table (fmu/cpp/variables.inc, checked in; tests/test_fmu_variables.py checks it
against this module), `expand(...)` the scalar variables of one robot for the XML.

Standard library only: CMake runs this at install time, where `plant` is not importable.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

MAX_DOF = 64          # compiled maximum; the instance state stays one flat struct
VR_BLOCK = 1024       # value references per group (>= 6 * MAX_DOF)

# Units per joint type (revolute, prismatic).
_JOINT_UNITS: dict[str, tuple[str, str]] = {
    "pos": ("rad", "m"),
    "vel": ("rad/s", "m/s"),
    "acc": ("rad/s2", "m/s2"),
    "eff": ("N.m", "N"),
    "visc": ("N.m.s/rad", "N.s/m"),
    "arm": ("kg.m2", "kg"),
}

INERTIA_NAMES = ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")


@dataclass(frozen=True)
class Group:
    """One array of the instance state.

    `per_joint`: the group has `width` entries per joint (size width*n), else `width`.
    `name`: format string with {k} (1-based joint/link), {j} (1-based component) and
    {c} (component label from `labels`). `unit`: a unit name, or a key of _JOINT_UNITS
    (per joint type), or a tuple of units per component.
    """

    id: int
    field: str
    per_joint: bool
    width: int
    name: str
    causality: str      # input | output | parameter
    variability: str    # continuous | tunable | fixed
    unit: str | tuple[str, ...]
    description: str
    labels: tuple[str, ...] = ()
    type: str = "Real"                    # Real | Integer (stored as a double in C++)
    minimum: str | None = None            # XML min / max attributes
    maximum: str | None = None
    # Views split a group into variables of one unit each: (name, offset, width,
    # description). The group's own names stay as local aliases (same value reference).
    views: tuple[tuple[str, int, int, str], ...] = ()

    def size(self, n: int) -> int:
        return self.width * n if self.per_joint else self.width

    @property
    def capacity(self) -> int:
        return self.width * MAX_DOF if self.per_joint else self.width


_WRENCH_UNITS = ("N.m", "N.m", "N.m", "N", "N", "N")
_WRENCH_VIEWS = (
    ("moment_tip[{j}]", 0, 3, "Moment the flange exerts on its environment, about the flange "
     "origin, world axes, component {j}"),
    ("force_tip[{j}]", 3, 3, "Force the flange exerts on its environment, world axes, "
     "component {j}"),
)
_TWIST_VIEWS = (
    ("omega_tip[{j}]", 0, 3, "Flange angular velocity, world axes, component {j}"),
    ("velocity_tip[{j}]", 3, 3, "Velocity of the flange origin, world axes, component {j}"),
)
_TWIST_UNITS = ("rad/s", "rad/s", "rad/s", "m/s", "m/s", "m/s")
_AXES = ("x", "y", "z")

GROUPS: tuple[Group, ...] = (
    Group(0, "tau", True, 1, "tau[{k}]", "input", "continuous", "eff",
          "Actuator torque (force for a prismatic joint) at joint {k}"),
    Group(1, "f_tip", False, 6, "f_tip[{j}]", "input", "continuous", _WRENCH_UNITS,
          "Wrench the flange exerts on its environment, [torque about the flange origin; "
          "force], world axes, component {j} (alias of moment_tip / force_tip)",
          views=_WRENCH_VIEWS),
    Group(2, "q", True, 1, "q[{k}]", "output", "continuous", "pos",
          "Position of joint {k} (continuous state)"),
    Group(3, "qd", True, 1, "qd[{k}]", "output", "continuous", "vel",
          "Velocity of joint {k} (continuous state, der(q[{k}]))"),
    Group(4, "qdd", True, 1, "qdd[{k}]", "output", "continuous", "acc",
          "Acceleration of joint {k} (der(qd[{k}])), depends directly on tau and f_tip"),
    Group(5, "p_tip", False, 3, "p_tip[{j}]", "output", "continuous", "m",
          "Flange origin position, world axes, component {j} (x, y, z)"),
    Group(6, "quat_tip", False, 4, "quat_tip[{j}]", "output", "continuous", "1",
          "Flange orientation as a unit quaternion [w, x, y, z] (scalar first), "
          "component {j}", ("w", "x", "y", "z")),
    Group(7, "v_tip", False, 6, "v_tip[{j}]", "output", "continuous", _TWIST_UNITS,
          "Flange twist [angular velocity; velocity of the flange origin], world axes, "
          "component {j} (alias of omega_tip / velocity_tip)", views=_TWIST_VIEWS),
    Group(8, "mass", True, 1, "link[{k}].mass", "parameter", "tunable", "kg",
          "Mass of link {k} (>= 0)", minimum="0"),
    Group(9, "com", True, 3, "link[{k}].com[{j}]", "parameter", "tunable", "m",
          "Centre of mass of link {k} in its body frame, component {j}"),
    Group(10, "inertia", True, 6, "link[{k}].{c}", "parameter", "tunable", "kg.m2",
          "Inertia tensor element {c} of link {k} about its centre of mass, body axes "
          "(tensor elements: Ixy = -integral(x y dm))", INERTIA_NAMES),
    Group(11, "payload_mass", False, 1, "payload.mass", "parameter", "tunable", "kg",
          "Payload mass, rigidly attached to the flange (>= 0)", minimum="0"),
    Group(12, "payload_com", False, 3, "payload.com[{j}]", "parameter", "tunable", "m",
          "Payload centre of mass in flange axes, component {j}"),
    Group(13, "payload_inertia", False, 6, "payload.{c}", "parameter", "tunable", "kg.m2",
          "Payload inertia tensor element {c} about its centre of mass, flange axes",
          INERTIA_NAMES),
    Group(14, "viscous", True, 1, "joint[{k}].viscous", "parameter", "tunable", "visc",
          "Viscous friction coefficient of joint {k} (>= 0)", minimum="0"),
    Group(15, "coulomb", True, 1, "joint[{k}].coulomb", "parameter", "tunable", "eff",
          "Coulomb friction torque (force) of joint {k} (>= 0)", minimum="0"),
    Group(16, "armature", True, 1, "joint[{k}].armature", "parameter", "tunable", "arm",
          "Rotor inertia reflected to joint {k} (added to the mass-matrix diagonal, >= 0)",
          minimum="0"),
    Group(17, "gravity", False, 3, "gravity[{j}]", "parameter", "tunable", "m/s2",
          "Gravity acceleration vector, world axes, component {j}"),
    Group(18, "q0", True, 1, "q0[{k}]", "parameter", "fixed", "pos",
          "Initial position of joint {k}"),
    Group(19, "qd0", True, 1, "qd0[{k}]", "parameter", "fixed", "vel",
          "Initial velocity of joint {k}"),
    Group(20, "h_internal", False, 1, "h_internal", "parameter", "tunable", "s",
          "Internal fixed step of the co-simulation RK4 integrator (> 0); a shorter last "
          "substep ends each communication step exactly", minimum="1e-09", maximum="1"),
    Group(21, "q_min", True, 1, "q_min[{k}]", "parameter", "tunable", "pos",
          "Lower end of the range of joint {k} (range_policy decides what leaving it does)"),
    Group(22, "q_max", True, 1, "q_max[{k}]", "parameter", "tunable", "pos",
          "Upper end of the range of joint {k}"),
    Group(23, "qd_max", True, 1, "qd_max[{k}]", "parameter", "tunable", "vel",
          "Speed limit of joint {k}: |qd[{k}]| above it is a limit excursion", minimum="0"),
    Group(24, "tau_max", True, 1, "tau_max[{k}]", "parameter", "tunable", "eff",
          "Torque (force) limit of joint {k}: |tau[{k}]| above it is a limit excursion",
          minimum="0"),
    Group(25, "range_policy", False, 1, "range_policy", "parameter", "tunable", "",
          "What a joint leaving its range [q_min, q_max], a speed above qd_max or a torque "
          "input above tau_max does: 0 ignore, 1 log (once per excursion, status OK), "
          "2 warning (fmi2Warning), 3 error (fmi2Error)", type="Integer", minimum="0",
          maximum="3"),
    Group(26, "max_substeps", False, 1, "max_substeps", "parameter", "tunable", "",
          "Most internal RK4 substeps one doStep may take; a longer step fails with "
          "fmi2Error before computing", type="Integer", minimum="1"),
)

GROUP = {g.field: g for g in GROUPS}
PARAMETER_GROUPS = tuple(g for g in GROUPS if g.causality == "parameter")

# Unit definitions: exponents of (kg, m, s, rad).
UNITS: dict[str, tuple[int, int, int, int]] = {
    "1": (0, 0, 0, 0),
    "s": (0, 0, 1, 0),
    "kg": (1, 0, 0, 0),
    "m": (0, 1, 0, 0),
    "m/s": (0, 1, -1, 0),
    "m/s2": (0, 1, -2, 0),
    "rad": (0, 0, 0, 1),
    "rad/s": (0, 0, -1, 1),
    "rad/s2": (0, 0, -2, 1),
    "N": (1, 1, -2, 0),
    "N.m": (1, 2, -2, 0),
    "kg.m2": (1, 2, 0, 0),
    "N.s/m": (1, 0, -1, 0),
    "N.m.s/rad": (1, 2, -1, -1),
}


# Quantity and display unit per unit (modelDescription.xml: quantity="...", displayUnit).
QUANTITIES: dict[str, str] = {
    "s": "Time", "kg": "Mass", "m": "Length", "m/s": "Velocity", "m/s2": "Acceleration",
    "rad": "Angle", "rad/s": "AngularVelocity", "rad/s2": "AngularAcceleration",
    "N": "Force", "N.m": "Torque", "kg.m2": "MomentOfInertia",
    "N.s/m": "TranslationalDampingConstant", "N.m.s/rad": "RotationalDampingConstant",
}
DEG = 180.0 / 3.141592653589793
DISPLAY_UNITS: dict[str, tuple[str, float]] = {
    "rad": ("deg", DEG), "rad/s": ("deg/s", DEG), "rad/s2": ("deg/s2", DEG),
}


@dataclass(frozen=True)
class Variable:
    """One scalar FMI variable of a robot.

    `alias`: an old name kept for a value reference whose primary name is a view
    (f_tip[j] -> moment_tip / force_tip); FMI 2.0 allows one input per alias set, so
    aliases are `local` (readable by every importer)."""

    name: str
    vr: int
    group: Group
    index: int          # flat index in the group's array (0-based)
    unit: str
    description: str
    alias: bool = False

    @property
    def causality(self) -> str:
        return "local" if self.alias else self.group.causality

    @property
    def type(self) -> str:
        return self.group.type

    @property
    def bounds(self) -> tuple[str | None, str | None]:
        """The XML (min, max) of this variable: its group's, and >= 0 for a diagonal
        element of an inertia tensor (a moment of inertia; the products may be negative).
        The same in both FMI versions."""
        g = self.group
        if g.field in INERTIA_GROUPS and g.labels[self.index % 6] in INERTIA_DIAGONAL:
            return "0.0", g.maximum
        return g.minimum, g.maximum


INERTIA_GROUPS = ("inertia", "payload_inertia")
INERTIA_DIAGONAL = ("Ixx", "Iyy", "Izz")


def _unit(group: Group, k: int, j: int, joint_types: list[str]) -> str:
    if isinstance(group.unit, tuple):
        return group.unit[j]
    if group.unit in _JOINT_UNITS:
        return _JOINT_UNITS[group.unit][0 if joint_types[k] == "revolute" else 1]
    return group.unit


def expand(joint_types: list[str], joint_names: list[str] | None = None,
           link_names: list[str] | None = None) -> list[Variable]:
    """All scalar variables of a robot with these joints, in group then index order
    (a group with views: the views' variables, then the group's names as aliases)."""
    n = len(joint_types)
    if not 1 <= n <= MAX_DOF:
        raise ValueError(f"dof must be in 1..{MAX_DOF}, got {n}")
    out: list[Variable] = []
    for g in GROUPS:
        for view, offset, width, vdesc in g.views:
            for j in range(width):
                idx = offset + j
                out.append(Variable(view.format(j=j + 1), g.id * VR_BLOCK + idx, g, idx,
                                    _unit(g, 0, idx, joint_types), vdesc.format(j=j + 1)))
        for idx in range(g.size(n)):
            k, j = (idx // g.width, idx % g.width) if g.per_joint else (0, idx)
            fmt = {"k": k + 1, "j": j + 1, "c": g.labels[j] if g.labels else ""}
            desc = g.description.format(**fmt)
            if g.per_joint and g.field in ("mass", "com", "inertia") and link_names:
                desc += f" ('{link_names[k]}')"
            elif g.per_joint and joint_names:
                desc += f" ('{joint_names[k]}')"
            out.append(Variable(g.name.format(**fmt), g.id * VR_BLOCK + idx, g, idx,
                                _unit(g, k, j, joint_types), desc, alias=bool(g.views)))
    return out


_CAUS = {"input": "kInput", "output": "kOutput", "parameter": "kParameter"}
_VARI = {"continuous": "kContinuous", "tunable": "kTunable", "fixed": "kFixed"}


def header() -> str:
    """The C++ view of the table (fmu/cpp/variables.inc): X-macro rows
    SOA_GROUP(id, field, per_joint, width, capacity, causality, variability, "name",
    "labels", is_integer) and SOA_VIEW(group_id, offset, width, "name")."""
    lines = [
        "// GENERATED by fmu/variables.py (python fmu/variables.py > fmu/cpp/variables.inc).",
        "// Do not edit: tests/test_fmu_variables.py checks this file against the table.",
        f"#define SOA_MAX_DOF {MAX_DOF}",
        f"#define SOA_VR_BLOCK {VR_BLOCK}",
        f"#define SOA_N_GROUPS {len(GROUPS)}",
        "#define SOA_GROUPS(SOA_GROUP) \\",
    ]
    for g in GROUPS:
        lines.append(
            f"  SOA_GROUP({g.id}, {g.field}, {int(g.per_joint)}, {g.width}, {g.capacity}, "
            f"{_CAUS[g.causality]}, {_VARI[g.variability]}, \"{g.name}\", "
            f"\"{','.join(g.labels)}\", {int(g.type == 'Integer')}) \\"
        )
    lines += ["", "#define SOA_VIEWS(SOA_VIEW) \\"]
    for g in GROUPS:
        for view, offset, width, _d in g.views:
            lines.append(f"  SOA_VIEW({g.id}, {offset}, {width}, \"{view}\") \\")
    lines.append("")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(header())
