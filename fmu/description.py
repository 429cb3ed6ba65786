"""modelDescription.xml, the binary's resource file and the .fmu archive, from a robot spec.

A *spec* is a plain dict: `name`, `joint_types`, `joint_names`, `link_names`,
`description` (the flat arrays of `Robot.description()`, as lists or numpy arrays),
`position_limits` (n pairs), optional `q0`, `qd0`, `h_internal`. `spec_from_robot`
makes one from a `plant.Robot`; `spec_from_json` from the JSON layout of
plant/data/irb6620.json without importing `plant` (CMake builds the shipped IRB 6620
FMU with it at install time, where the compiled extension is not importable).

Standard library only.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import uuid
import zipfile
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

from .variables import GROUP, GROUPS, UNITS, VR_BLOCK, Variable, expand

MODEL_IDENTIFIER = "soacosim_robot"
BINARY_NAME = MODEL_IDENTIFIER + ".so"
RESOURCE_NAME = "robot.txt"
RESOURCE_VERSION = 1
DEFAULT_H_INTERNAL = 1e-3

# Geometry and limits: read by the binary from resources/robot.txt, not FMI variables.
_GEOMETRY = (("type", 1), ("R_joint", 9), ("p_joint", 3), ("axis", 3))
_TIP = (("R_tip", 9), ("p_tip", 3))


def _flat(x: Any) -> list[float]:
    if hasattr(x, "tolist"):
        x = x.tolist()
    out: list[float] = []

    def rec(v: Any) -> None:
        if isinstance(v, (list, tuple)):
            for e in v:
                rec(e)
        else:
            out.append(float(v))

    rec(x)
    return out


def _sym6(I9: list[float]) -> list[float]:
    """[Ixx, Ixy, Ixz, Iyy, Iyz, Izz] of a row-major 3x3."""
    return [I9[0], I9[1], I9[2], I9[4], I9[5], I9[8]]


def parameter_starts(spec: dict[str, Any]) -> dict[str, list[float]]:
    """Start value of every parameter group, in the group's flat order."""
    d = spec["description"]
    n = len(spec["joint_types"])
    Ic = _flat(d["I_com"])
    starts = {
        "mass": _flat(d["mass"]),
        "com": _flat(d["com"]),
        "inertia": [v for k in range(n) for v in _sym6(Ic[9 * k:9 * k + 9])],
        "payload_mass": _flat(d["payload_mass"]),
        "payload_com": _flat(d["payload_com"]),
        "payload_inertia": _sym6(_flat(d["payload_I_com"])),
        "viscous": _flat(d["viscous"]),
        "coulomb": _flat(d["coulomb"]),
        "armature": _flat(d["armature"]),
        "gravity": _flat(d["gravity"]),
        "q0": _flat(spec.get("q0", [0.0] * n)),
        "qd0": _flat(spec.get("qd0", [0.0] * n)),
        "h_internal": [float(spec.get("h_internal", DEFAULT_H_INTERNAL))],
    }
    for g in GROUPS:
        if g.causality == "parameter":
            values = starts[g.field]
            if len(values) != g.size(n):
                raise ValueError(f"{g.field}: expected {g.size(n)} values, got {len(values)}")
            bad = [v for v in values if not math.isfinite(v)]
            if bad:
                raise ValueError(f"{g.field}: start values must be finite, got {bad}")
    if starts["h_internal"][0] <= 0.0:
        raise ValueError(f"h_internal must be > 0, got {starts['h_internal'][0]}")
    return starts


def _line(key: str, values: list[float]) -> str:
    return key + " " + " ".join(repr(float(v)) for v in values)


def resource_text(spec: dict[str, Any]) -> tuple[str, str]:
    """(GUID, text of resources/robot.txt). The GUID is a hash of everything else the
    binary reads, so a description and a resource file from different builds never pair."""
    d = spec["description"]
    n = len(spec["joint_types"])
    lines = [f"dof {n}"]
    for key, _w in _GEOMETRY + _TIP:
        lines.append(_line(key, _flat(d[key])))
    lim = _flat(spec["position_limits"])
    lines.append(_line("q_min", lim[0::2]))
    lines.append(_line("q_max", lim[1::2]))
    for field, values in parameter_starts(spec).items():
        lines.append(_line(field, values))
    body = "\n".join(lines) + "\n"
    guid = "{" + str(uuid.UUID(hashlib.sha1(body.encode()).hexdigest()[:32])) + "}"
    text = f"soacosim-fmu {RESOURCE_VERSION}\nguid {guid}\n" + body + "end\n"
    return guid, text


def _deps(indices: list[int]) -> str:
    return " ".join(str(i) for i in sorted(indices))


def model_description(spec: dict[str, Any], guid: str) -> str:
    """modelDescription.xml (FMI 2.0, co-simulation and model exchange)."""
    n = len(spec["joint_types"])
    variables = expand(spec["joint_types"], spec.get("joint_names"), spec.get("link_names"))
    starts = parameter_starts(spec)
    index = {v.vr: i + 1 for i, v in enumerate(variables)}   # 1-based XML index

    def idx(field: str, k: int) -> int:
        return index[GROUP[field].id * VR_BLOCK + k]

    q_idx = [idx("q", k) for k in range(n)]
    qd_idx = [idx("qd", k) for k in range(n)]
    in_idx = [idx("tau", k) for k in range(n)] + [idx("f_tip", j) for j in range(6)]
    used_units = sorted({v.unit for v in variables})

    common = ('canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
              'providesDirectionalDerivative="true" canNotUseMemoryManagementFunctions="true"')
    name = spec.get("name", "robot")
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(name)} guid="{guid}"',
        f'  description={quoteattr(f"{name}: SOA rigid-body dynamics, {n} joints")}',
        '  generationTool="soacosim" variableNamingConvention="structured"',
        '  numberOfEventIndicators="0">',
        f'  <ModelExchange modelIdentifier="{MODEL_IDENTIFIER}" '
        f'completedIntegratorStepNotNeeded="false" {common}/>',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
        'canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" '
        f'maxOutputDerivativeOrder="0" {common}/>',
        "  <UnitDefinitions>",
    ]
    for u in used_units:
        kg, m, s, rad = UNITS[u]
        attrs = "".join(f' {a}="{e}"' for a, e in (("kg", kg), ("m", m), ("s", s), ("rad", rad))
                        if e)
        out.append(f"    <Unit name={quoteattr(u)}><BaseUnit{attrs}/></Unit>")
    out += [
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusWarning" description="Warnings: a joint left its range"/>',
        '    <Category name="logStatusError" description="Errors: bad input, call sequence"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.001"/>',
        "  <ModelVariables>",
    ]

    def scalar(v: Variable, inner: str, extra: str = "") -> str:
        g = v.group
        return (f"    <ScalarVariable name={quoteattr(v.name)} valueReference=\"{v.vr}\" "
                f"causality=\"{g.causality}\" variability=\"{g.variability}\"{extra} "
                f"description={quoteattr(v.description)}>{inner}</ScalarVariable>")

    for v in variables:
        g = v.group
        unit = f' unit={quoteattr(v.unit)}'
        if g.causality == "input":
            out.append(scalar(v, f'<Real start="0.0"{unit}/>'))
        elif g.causality == "output":
            deriv = ""
            if g.field == "qd":
                deriv = f' derivative="{q_idx[v.index]}"'
            elif g.field == "qdd":
                deriv = f' derivative="{qd_idx[v.index]}"'
            out.append(scalar(v, f"<Real{unit}{deriv}/>", ' initial="calculated"'))
        else:
            start = repr(starts[g.field][v.index])
            lo = ' min="0.0"' if g.field in ("mass", "payload_mass", "viscous", "coulomb",
                                              "armature") else ""
            out.append(scalar(v, f'<Real start="{start}"{unit}{lo}/>', ' initial="exact"'))
    out.append(
        f'    <ScalarVariable name="dof" valueReference="0" causality="local" '
        f'variability="constant" initial="exact" description="Number of joints (fixed by '
        f'this description)"><Integer start="{n}"/></ScalarVariable>'
    )
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    # Direct dependencies (notes section 4): q and qd are states; qdd depends on
    # everything, the tip outputs on the states only.
    deps: dict[int, list[int]] = {}
    for v in variables:
        g = v.group
        if g.field == "q":
            deps[index[v.vr]] = [q_idx[v.index]]
        elif g.field == "qd":
            deps[index[v.vr]] = [qd_idx[v.index]]
        elif g.field == "qdd":
            deps[index[v.vr]] = q_idx + qd_idx + in_idx
        elif g.field in ("p_tip", "quat_tip"):
            deps[index[v.vr]] = q_idx
        elif g.field == "v_tip":
            deps[index[v.vr]] = q_idx + qd_idx
    for i in sorted(deps):
        out.append(f'      <Unknown index="{i}" dependencies="{_deps(deps[i])}"/>')
    out += ["    </Outputs>", "    <Derivatives>"]
    for i in sorted(qd_idx) + sorted(idx("qdd", k) for k in range(n)):
        out.append(f'      <Unknown index="{i}" dependencies="{_deps(deps[i])}"/>')
    out += ["    </Derivatives>", "    <InitialUnknowns>"]
    for i in sorted(deps):
        out.append(f'      <Unknown index="{i}"/>')
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def write_fmu(spec: dict[str, Any], binary: str | os.PathLike[str],
              path: str | os.PathLike[str]) -> Path:
    """Pack modelDescription.xml, the generic binary and resources/robot.txt into `path`."""
    binary = Path(binary)
    if not binary.is_file():
        raise FileNotFoundError(f"FMU binary not found: {binary}")
    guid, res = resource_text(spec)
    xml = model_description(spec, guid)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", xml)
        z.write(binary, f"binaries/linux64/{BINARY_NAME}")
        z.writestr(f"resources/{RESOURCE_NAME}", res)
        if spec.get("source"):  # where the robot came from (URDF file, tip, locks)
            z.writestr("resources/source.json", json.dumps(spec["source"], indent=1) + "\n")
        z.writestr("documentation/index.html",
                   "<html><body><p>" + escape(spec.get("name", "robot")) +
                   ": soacosim SOA robot FMU. Variables: see fmu/README.md of soacosim."
                   "</p></body></html>\n")
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------- JSON
def _rotation_rpy(rpy: list[float]) -> list[float]:
    """URDF convention R = Rz(yaw) Ry(pitch) Rx(roll), as plant.robot.rotation_rpy."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    return [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr]


def spec_from_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A spec from the JSON layout read by plant.Robot.from_dict (no numpy, no plant)."""
    doc = json.loads(Path(path).read_text())
    links = doc["links"]
    flange = doc.get("flange", {})
    axes = []
    for link in links:
        a = [float(x) for x in link["axis"]]
        nrm = math.sqrt(sum(x * x for x in a))
        axes += [x / nrm for x in a]
    desc = {
        "type": [0.0 if link.get("type", "revolute") == "revolute" else 1.0 for link in links],
        "R_joint": [v for link in links for v in _rotation_rpy(link.get("origin_rpy", (0, 0, 0)))],
        "p_joint": [float(v) for link in links for v in link["origin_xyz"]],
        "axis": axes,
        "mass": [float(link["mass"]) for link in links],
        "com": [float(v) for link in links for v in link["com"]],
        "I_com": _flat([link["inertia_com"] for link in links]),
        "R_tip": _flat(flange.get("rotation", [[1, 0, 0], [0, 1, 0], [0, 0, 1]])),
        "p_tip": _flat(flange.get("origin_xyz", (0, 0, 0))),
        "gravity": _flat(doc.get("gravity", (0, 0, -9.81))),
        "payload_mass": [0.0],
        "payload_com": [0.0, 0.0, 0.0],
        "payload_I_com": [0.0] * 9,
        "viscous": [float(link.get("viscous", 0.0)) for link in links],
        "coulomb": [float(link.get("coulomb", 0.0)) for link in links],
        "armature": [float(link.get("armature", 0.0)) for link in links],
    }
    return {
        "name": doc.get("name", "robot"),
        "joint_types": [link.get("type", "revolute") for link in links],
        "joint_names": [link["joint"] for link in links],
        "link_names": [link["name"] for link in links],
        "description": desc,
        "position_limits": [list(link.get("position_limit", (-math.inf, math.inf)))
                            for link in links],
    }
