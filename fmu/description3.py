"""The FMI 3.0 modelDescription.xml and .fmu, from the same robot spec and variable table
as the FMI 2.0 one (fmu/description.py, fmu/variables.py).

FMI 3.0 has array variables: a run of consecutive elements of one group becomes one
variable whose value reference is the FMI 2.0 value reference of its first element
(fmu/cpp/fmi3.cpp decodes it the same way):
- a name template ending in ``[{k}]`` is one array over the joints: ``tau``, ``q``, ``q0``
  (``[n]``);
- one ending in ``[{j}]`` is one array per row: ``gravity`` [3], ``quat_tip`` [4],
  ``link[2].com`` [3];
- a split group (views of one unit each) is one array per view: ``moment_tip`` [3],
  ``force_tip`` [3], ``omega_tip`` [3], ``velocity_tip`` [3] (the FMI 2.0 aliases
  ``f_tip``/``v_tip`` mix units and have no FMI 3.0 counterpart: an FMI 3.0 alias has the
  shape of its variable);
- anything else stays a scalar: ``link[2].mass``, ``link[2].Ixx``, ``h_internal``.
So every FMI 2.0 scalar name is either an FMI 3.0 variable or ``array[i]`` of one.
`range_policy` is an Enumeration (type RangePolicy) with the values of the FMI 2.0
Integer; the other Integer parameters are Int32.

Standard library only (CMake packs the default FMU with it at install time).
"""

from __future__ import annotations

import os
import re
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

from . import description as d2
from .variables import DISPLAY_UNITS, GROUP, GROUPS, QUANTITIES, Group, Variable, expand

FMI_VERSION = "3.0"
# Value references outside the groups (fmu/cpp/fmi3.cpp: kTimeVr, kDofVr). FMI 3.0 value
# references are unique over all types, so `dof` cannot keep the FMI 2.0 Integer's 0.
TIME_VR = 1_000_000_000
DOF_VR = 1_000_000_001
# FMI 3.0 platform tuples (section 2.5.1.1) of the FMI 2.0 platform folders.
PLATFORM_TUPLES = {"linux64": "x86_64-linux", "win64": "x86_64-windows",
                   "darwin64": "x86_64-darwin", "aarch64-darwin": "aarch64-darwin"}
LIBRARY_SUFFIXES = {"x86_64-linux": ".so", "x86_64-windows": ".dll",
                    "x86_64-darwin": ".dylib", "aarch64-darwin": ".dylib"}
# Enumeration types: group field -> (type name, item names for values 0, 1, ...).
ENUMERATIONS: dict[str, tuple[str, tuple[tuple[str, str], ...]]] = {
    "range_policy": ("RangePolicy", (
        ("ignore", "Limit excursions are not checked"),
        ("log", "Each excursion is logged once (category logLimits), status OK"),
        ("warning", "Each excursion returns fmi3Warning once, with a message"),
        ("error", "An excursion returns fmi3Error"),
    )),
}

_INDEX = re.compile(r"^(.*)\[(\d+)\]$")


@dataclass
class Variable3:
    """One FMI 3.0 variable: `elements` are the FMI 2.0 scalars it holds, in order."""

    name: str
    group: Group
    elements: list[Variable]
    is_array: bool
    view: int = -1          # index into group.views, or -1

    @property
    def vr(self) -> int:
        return self.elements[0].vr

    @property
    def size(self) -> int:
        return len(self.elements)

    @property
    def type(self) -> str:
        if self.group.type != "Integer":
            return "Float64"
        return "Enumeration" if self.group.field in ENUMERATIONS else "Int32"

    @property
    def unit(self) -> str | None:
        units = {e.unit for e in self.elements}
        return units.pop() if len(units) == 1 and "" not in units else None


def _is_array(g: Group) -> bool:
    return bool(g.views) or g.name.endswith(("[{k}]", "[{j}]"))


def variables3(joint_types: list[str], joint_names: list[str] | None = None,
               link_names: list[str] | None = None) -> list[Variable3]:
    """The FMI 3.0 variables of a robot (besides `time` and `dof`), in table order."""
    out: list[Variable3] = []
    for v in expand(joint_types, joint_names, link_names):
        if v.alias:  # f_tip / v_tip: mixed units, no FMI 3.0 variable
            continue
        g = v.group
        if not _is_array(g):
            out.append(Variable3(v.name, g, [v], False))
            continue
        base = _INDEX.match(v.name).group(1)
        view = next((i for i, (_n, off, w, _d) in enumerate(g.views)
                     if off <= v.index < off + w), -1)
        last = out[-1] if out else None
        if last is not None and last.group is g and last.name == base and last.view == view:
            last.elements.append(v)
        else:
            out.append(Variable3(base, g, [v], True, view))
    return out


def _description(v: Variable3, joint_names: list[str] | None) -> str:
    g = v.group
    if not v.is_array:
        return v.elements[0].description
    if v.view >= 0:
        text = g.views[v.view][3].format(j="j")
    elif g.name.endswith("[{k}]"):
        text = g.description.format(k="k", j="j", c="")
        if joint_names:
            text += " (element k: joint " + ", ".join(f"'{n}'" for n in joint_names) + ")"
    else:  # one row of a per-joint group, or a fixed-size group
        e = v.elements[0]
        k = e.index // g.width if g.per_joint else 0
        text = g.description.format(k=k + 1, j="j", c="")
        suffix = e.description[len(g.description.format(k=k + 1, j=1, c="")):]
        text += suffix
    units = [e.unit for e in v.elements]
    if v.unit is None and any(units):
        text += " [units per element: " + ", ".join(units) + "]"
    return text


def _int(x: float) -> str:
    return str(int(x))


def _header3(spec: dict[str, Any], token: str) -> list[str]:
    """From the XML declaration to the <CoSimulation> element."""
    name = d2.model_name(spec)
    common = ('canGetAndSetFMUState="true" canSerializeFMUState="true" '
              'providesDirectionalDerivatives="true" providesAdjointDerivatives="true"')
    return [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="{FMI_VERSION}" modelName={quoteattr(name)}',
        f'  instantiationToken="{token}"',
        *d2.identity_attributes(name, len(spec["joint_types"]), d2._now()),
        '  variableNamingConvention="structured">',
        f'  <ModelExchange modelIdentifier="{d2.MODEL_IDENTIFIER}" '
        f'needsCompletedIntegratorStep="true" {common}/>',
        f'  <CoSimulation modelIdentifier="{d2.MODEL_IDENTIFIER}" '
        'canHandleVariableCommunicationStepSize="true" maxOutputDerivativeOrder="0" '
        f'hasEventMode="false" {common}/>',
    ]


def unit_type(unit: str) -> str:
    """The name of the <Float64Type> that carries `unit`: its quantity (Angle, Torque, ...)
    where it has one, else Unit_ and the unit ("1": Dimensionless)."""
    if unit in QUANTITIES:
        return QUANTITIES[unit]
    return "Dimensionless" if unit == "1" else "Unit_" + re.sub(r"\W", "_", unit)


def _type_definitions(units: list[str]) -> list[str]:
    """<TypeDefinitions>: a Float64Type per unit (quantity, unit, display unit: what every
    importer reads, as the Reference FMUs declare them; the variables name it with
    declaredType), then the Enumeration types of the table's groups."""
    out = ["  <TypeDefinitions>"]
    for u in units:
        attrs = [f"name={quoteattr(unit_type(u))}"]
        if u in QUANTITIES:
            attrs.append(f'quantity="{QUANTITIES[u]}"')
        attrs.append(f"unit={quoteattr(u)}")
        if u in DISPLAY_UNITS:
            attrs.append(f'displayUnit="{DISPLAY_UNITS[u][0]}"')
        out.append("    <Float64Type " + " ".join(attrs) + "/>")
    for field, (tname, items) in ENUMERATIONS.items():
        if field not in GROUP:
            continue
        out.append(f"    <EnumerationType name={quoteattr(tname)}>")
        for value, (item, desc) in enumerate(items):
            out.append(f"      <Item name={quoteattr(item)} value=\"{value}\" "
                       f"description={quoteattr(desc)}/>")
        out.append("    </EnumerationType>")
    out.append("  </TypeDefinitions>")
    return out


# The state each derivative output is the derivative of.
_STATE_OF = {"qd": "q", "qdd": "qd"}


def _variable(v: Variable3, starts: dict[str, list[float]],
              by_field: dict[str, list[Variable3]], joint_names: list[str] | None) -> str:
    """One <Float64>, <Int32> or <Enumeration> element (with its <Dimension> if an array)."""
    g = v.group
    attrs = [f"name={quoteattr(v.name)}", f'valueReference="{v.vr}"',
             f'causality="{g.causality}"', f'variability="{g.variability}"']
    if g.causality == "parameter":
        attrs.append('initial="exact"')
    elif g.causality == "output":
        attrs.append('initial="calculated"')
    if v.type == "Enumeration":
        attrs.append(f'declaredType="{ENUMERATIONS[g.field][0]}"')
    if v.type == "Float64" and v.unit:
        attrs.append(f"declaredType={quoteattr(unit_type(v.unit))}")
    # An array holds one group's elements; an inertia element is a scalar of its own.
    low, high = v.elements[0].bounds
    if low is not None:
        attrs.append(f'min="{low}"')
    if high is not None:
        attrs.append(f'max="{high}"')
    if g.field in _STATE_OF:
        attrs.append(f'derivative="{by_field[_STATE_OF[g.field]][0].vr}"')
    if g.causality == "input":
        attrs.append('start="' + " ".join("0" for _ in v.elements) + '"')
    elif g.causality == "parameter":
        fmt = d2._xml_real if v.type == "Float64" else _int
        attrs.append('start="' + " ".join(fmt(starts[g.field][e.index])
                                          for e in v.elements) + '"')
    attrs.append(f"description={quoteattr(_description(v, joint_names))}")
    head = f"    <{v.type} " + " ".join(attrs)
    if v.is_array:
        return head + f'>\n      <Dimension start="{v.size}"/>\n    </{v.type}>'
    return head + "/>"


def _model_structure3(vs: list[Variable3], by_field: dict[str, list[Variable3]]) -> list[str]:
    """<ModelStructure> by value reference. Direct dependencies (as the FMI 2.0
    description): q and qd are the states; qdd depends on the states and every input, the
    flange outputs on the states only. Initialization: the states come from q0 / qd0; qdd
    also from the inputs and every dynamics parameter (not the limits, policies or
    h_internal)."""
    def vrs(*fields: str) -> list[int]:
        return [v.vr for f in fields for v in by_field.get(f, [])]

    inputs = vrs("tau", "f_tip")
    dyn = vrs(*d2.PARAMETER_KEYS)
    deps = {"q": vrs("q"), "qd": vrs("qd"), "qdd": vrs("q", "qd") + inputs,
            "p_tip": vrs("q"), "quat_tip": vrs("q"), "v_tip": vrs("q", "qd")}
    init = {"q": vrs("q0"), "qd": vrs("qd0"), "qdd": vrs("q0", "qd0") + inputs + dyn,
            "p_tip": vrs("q0"), "quat_tip": vrs("q0"), "v_tip": vrs("q0", "qd0")}

    def unknown(tag: str, v: Variable3, table: dict[str, list[int]]) -> str:
        dep = " ".join(str(x) for x in table[v.group.field])
        return f'    <{tag} valueReference="{v.vr}" dependencies="{dep}"/>'

    outputs = [v for v in vs if v.group.causality == "output"]
    return ["  <ModelStructure>",
            *(unknown("Output", v, deps) for v in outputs),
            *(unknown("ContinuousStateDerivative", v, deps)
              for v in by_field["qd"] + by_field["qdd"]),
            *(unknown("InitialUnknown", v, init) for v in outputs),
            "  </ModelStructure>"]


def model_description3(spec: dict[str, Any], token: str) -> str:
    """modelDescription.xml (FMI 3.0, co-simulation and model exchange)."""
    n = len(spec["joint_types"])
    joint_names = spec.get("joint_names")
    vs = variables3(spec["joint_types"], joint_names, spec.get("link_names"))
    starts = d2.parameter_starts(spec)
    by_field: dict[str, list[Variable3]] = {}
    for v in vs:
        by_field.setdefault(v.group.field, []).append(v)
    units = sorted({"s"} | {v.unit for v in vs if v.unit and v.type == "Float64"})
    out = [
        *_header3(spec, token),
        *d2.unit_definitions(units),
        *_type_definitions(units),
        *d2.log_categories(),
        f'  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.001" '
        f'tolerance="{d2.DEFAULT_TOLERANCE!r}"/>',
        "  <ModelVariables>",
        f'    <Float64 name="time" valueReference="{TIME_VR}" causality="independent" '
        f'variability="continuous" declaredType="{unit_type("s")}" '
        'description="Simulation time"/>',
        *(_variable(v, starts, by_field, joint_names) for v in vs),
        f'    <Int32 name="dof" valueReference="{DOF_VR}" causality="local" '
        f'variability="constant" start="{n}" description="Number of joints (fixed by '
        'this description)"/>',
        "  </ModelVariables>",
        *_model_structure3(vs, by_field),
        "  <Annotations>", '    <Annotation type="soacosim">',
        *d2.robot_annotation(spec, "      "),
        "    </Annotation>", "  </Annotations>",
        "</fmiModelDescription>", "",
    ]
    return "\n".join(out)


# The translation units of the FMI 3.0 source FMU (sources/buildDescription.xml).
COMPILED_SOURCES3 = ("fmi3.cpp", "model.cpp", "soa.cpp")


def build_description() -> str:
    """sources/buildDescription.xml: plain C++17, -Isources (what importers pass), no
    defines."""
    files = "".join(f'\n        <SourceFile name="{f}"/>' for f in COMPILED_SOURCES3)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiBuildDescription fmiVersion="{FMI_VERSION}">\n'
        f'  <BuildConfiguration modelIdentifier="{d2.MODEL_IDENTIFIER}" '
        'description="The SOA robot FMU: FMI 3.0 layer, model and core; Eigen headers in '
        'sources/Eigen">\n'
        f'    <SourceFileSet language="C++17">{files}\n    </SourceFileSet>\n'
        "  </BuildConfiguration>\n"
        "</fmiBuildDescription>\n"
    )


def write_fmu3(spec: dict[str, Any], binaries: dict[str, str | os.PathLike[str]],
               path: str | os.PathLike[str], *,
               sources: str | os.PathLike[str] | None = None) -> Path:
    """Pack the FMI 3.0 modelDescription.xml, the FMI 3.0 binaries ({platform tuple:
    library}), resources/robot.txt, terminalsAndIcons/icon.png, documentation/ and, given
    `sources` (the sources.zip of fmu/crossbuild.py), sources/ with buildDescription.xml
    into `path` (written to a temporary name beside it, then renamed)."""
    for tup, lib in binaries.items():
        if tup not in LIBRARY_SUFFIXES:
            raise ValueError(f"unknown FMI 3.0 platform {tup!r} (known: "
                             f"{', '.join(LIBRARY_SUFFIXES)})")
        if not Path(lib).is_file():
            raise FileNotFoundError(f"FMU binary for {tup} not found: {lib}")
    if sources is not None and not Path(sources).is_file():
        raise FileNotFoundError(f"FMU sources not found: {sources}")
    if not binaries and sources is None:
        raise ValueError("an FMU needs binaries or sources")
    token, res = d2.resource_text(spec)
    xml = model_description3(spec, token)
    icon = d2.icon_png(spec)
    doc = d2.documentation_html(spec, token, icon)
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory: give the .fmu file to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp",
                                    dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            d2._zip_entry(z, "modelDescription.xml", xml.encode())
            for tup, lib in sorted(binaries.items()):
                d2._zip_entry(z, f"binaries/{tup}/{d2.MODEL_IDENTIFIER}"
                                 f"{LIBRARY_SUFFIXES[tup]}", Path(lib).read_bytes())
            d2._zip_entry(z, f"resources/{d2.RESOURCE_NAME}", res.encode())
            d2._zip_entry(z, "terminalsAndIcons/icon.png", icon)
            d2._zip_entry(z, "documentation/index.html", doc.encode())
            if sources is not None:
                with zipfile.ZipFile(sources) as src:
                    for name in sorted(src.namelist()):
                        if not name.endswith("/"):
                            d2._zip_entry(z, "sources/" + name, src.read(name))
                d2._zip_entry(z, "sources/buildDescription.xml", build_description().encode())
        os.chmod(tmp, 0o644 & ~d2._umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


__all__ = ["COMPILED_SOURCES3", "DOF_VR", "ENUMERATIONS", "GROUPS", "TIME_VR", "Variable3",
           "build_description", "model_description3", "unit_type", "variables3", "write_fmu3"]
