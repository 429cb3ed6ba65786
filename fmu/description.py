"""modelDescription.xml, the binary's resource file and the .fmu archive, from a robot spec.

A *spec* is a plain dict: `name`, `joint_types`, `joint_names`, `link_names`,
`description` (the flat arrays of `Robot.description()`, as lists or numpy arrays),
`position_limits` (n pairs), optional `velocity_limits`, `torque_limits` (n values,
inf = none), `provenance` (dict of text), `q0`, `qd0`, `h_internal`. `spec_from_robot`
makes one from a `plant.Robot`; `spec_from_json` from the JSON layout of
plant/data/irb6620.json without importing `plant` (CMake builds the shipped IRB 6620
FMU with it at install time, where the compiled extension is not importable).

Standard library only (the icon needs matplotlib, a dependency and build requirement).
"""

from __future__ import annotations

import base64
import datetime
import hashlib
import io
import json
import math
import os
import re
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

from .variables import (
    DISPLAY_UNITS,
    GROUP,
    GROUPS,
    QUANTITIES,
    UNITS,
    VR_BLOCK,
    Variable,
    expand,
)

MODEL_IDENTIFIER = "soacosim_robot"
BINARY_NAME = MODEL_IDENTIFIER + ".so"
RESOURCE_NAME = "robot.txt"
RESOURCE_VERSION = 2
DEFAULT_H_INTERNAL = 1e-3
DEFAULT_RANGE_POLICY = 1         # log
DEFAULT_MAX_SUBSTEPS = 1_000_000
DEFAULT_TOLERANCE = 1e-8         # model exchange: CVode at 1e-4 errs by 1e-3 rad in 0.3 s
AUTHOR = "soacosim contributors"
LICENSE = "BSD-3-Clause (soacosim); sources/Eigen: MPL-2.0 (see sources/LICENSES.txt)"
# FMI 2.0 platform folders and library suffixes.
PLATFORM_SUFFIX = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"}
# The log categories the binary accepts (fmu/cpp/fmi2.cpp kCategoryNames).
LOG_CATEGORIES = (
    ("logStatusWarning", "Warnings: limit excursions under range_policy = 2"),
    ("logStatusDiscard", "Discarded steps: the integration diverged"),
    ("logStatusError", "Errors: bad values, call sequence, limit excursions under "
     "range_policy = 3, max_substeps exceeded, singular dynamics"),
    ("logLimits", "Limit excursions (range, speed, torque) under range_policy = 1, "
     "status OK, once per excursion"),
    ("logAll", "Everything else (debug logging)"),
)


def package_version() -> str:
    """The soacosim version: installed metadata, else pyproject.toml (install time)."""
    try:
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version("soacosim")
        except PackageNotFoundError:
            pass
    except ImportError:  # pragma: no cover
        pass
    text = (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text()
    m = re.search(r'^version\s*=\s*"([^"]+)"', text, re.M)
    return m.group(1) if m else "0"


def model_name(spec: dict[str, Any]) -> str:
    """modelName: the robot's name without '/' (some tools take it for a path)."""
    return re.sub(r"[/\\]+", "-", str(spec.get("name", "robot"))).strip() or "robot"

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
    lim = _flat(spec["position_limits"])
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
        "q_min": lim[0::2],
        "q_max": lim[1::2],
        "qd_max": _flat(spec.get("velocity_limits", [math.inf] * n)),
        "tau_max": _flat(spec.get("torque_limits", [math.inf] * n)),
        "range_policy": [float(spec.get("range_policy", DEFAULT_RANGE_POLICY))],
        "max_substeps": [float(spec.get("max_substeps", DEFAULT_MAX_SUBSTEPS))],
    }
    for g in GROUPS:
        if g.causality == "parameter":
            values = starts[g.field]
            if len(values) != g.size(n):
                raise ValueError(f"{g.field}: expected {g.size(n)} values, got {len(values)}")
            bad = [v for v in values if math.isnan(v) or (math.isinf(v) and g.field not in (
                "q_min", "q_max", "qd_max", "tau_max"))]
            if bad:
                raise ValueError(f"{g.field}: start values must be finite, got {bad}")
    names = spec.get("joint_names") or [str(k + 1) for k in range(n)]
    for k, (lo, hi) in enumerate(zip(starts["q_min"], starts["q_max"], strict=True)):
        if lo > hi:  # the binary refuses it when initialisation ends, with this message
            raise ValueError(f"joint {k + 1} ('{names[k]}'): q_min = {lo} is above q_max = "
                             f"{hi} (an empty range); give q_min <= q_max")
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
    for field, values in parameter_starts(spec).items():
        lines.append(_line(field, values))
    body = "\n".join(lines) + "\n"
    guid = "{" + str(uuid.UUID(hashlib.sha1(body.encode()).hexdigest()[:32])) + "}"
    text = f"soacosim-fmu {RESOURCE_VERSION}\nguid {guid}\n" + body + "end\n"
    return guid, text


def _deps(indices: list[int]) -> str:
    return " ".join(str(i) for i in sorted(set(indices)))


def _xml_real(v: float) -> str:
    """xs:double text: INF / -INF for the unlimited limits."""
    if math.isinf(v):
        return "INF" if v > 0 else "-INF"
    return repr(float(v))


def _round(v: float) -> str:
    # 1e-9 absolute and 12 digits: the JSON reader's and plant.Robot's floats (computed
    # through different code) give the same text.
    return f"{round(float(v), 9) + 0.0:.12g}"


GEOMETRY_KEYS = ("type", "R_joint", "p_joint", "axis", "R_tip", "p_tip")
PARAMETER_KEYS = ("mass", "com", "inertia", "payload_mass", "payload_com", "payload_inertia",
                  "viscous", "coulomb", "armature", "gravity")


def fingerprint(spec: dict[str, Any]) -> dict[str, Any]:
    """The robot an FMU is built from, as hashes: `geometry` (joint frames, axes, flange:
    fixed in the binary), `parameters` (masses, CoMs, inertias, payload, friction,
    armature, gravity: settable parameters) and `robot` (both), with `name` and `dof`."""
    d = spec["description"]
    starts = parameter_starts(spec)

    def digest(parts: list[tuple[str, list[float]]]) -> str:
        text = "\n".join(k + " " + " ".join(_round(v) for v in vals) for k, vals in parts)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    geometry = digest([(k, _flat(d[k])) for k in GEOMETRY_KEYS])
    parameters = digest([(k, starts[k]) for k in PARAMETER_KEYS])
    return {"name": model_name(spec), "dof": len(spec["joint_types"]), "geometry": geometry,
            "parameters": parameters,
            "robot": hashlib.sha256((geometry + parameters).encode()).hexdigest()[:16]}


def _now() -> str:
    """generationDateAndTime, UTC; SOURCE_DATE_EPOCH (reproducible builds) wins."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    t = (datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc) if epoch else
         datetime.datetime.now(datetime.timezone.utc))
    return t.strftime("%Y-%m-%dT%H:%M:%SZ")


def _dependencies(spec: dict[str, Any], variables: list[Variable]) -> tuple[
        dict[int, list[int]], dict[int, list[int]], list[int], list[int]]:
    """(run-time dependencies, initialization dependencies) of every output by XML index,
    and the indices of the q and qd outputs."""
    n = len(spec["joint_types"])
    index = {(v.vr, v.type): i + 1 for i, v in enumerate(variables) if not v.alias}
    by_field: dict[str, list[int]] = {}
    for i, v in enumerate(variables):
        if not v.alias:
            by_field.setdefault(v.group.field, []).append(i + 1)
    q_idx, qd_idx = by_field["q"], by_field["qd"]
    in_idx = by_field["tau"] + by_field["f_tip"]
    # Initialization: the states come from q0 / qd0; qdd also from the inputs and every
    # dynamics parameter (not the limits, policies or h_internal).
    q0_idx, qd0_idx = by_field["q0"], by_field["qd0"]
    dyn = [i for f in PARAMETER_KEYS for i in by_field[f]]
    deps: dict[int, list[int]] = {}
    init: dict[int, list[int]] = {}
    for v in variables:
        if v.alias or v.group.causality != "output":
            continue
        i = index[(v.vr, v.type)]
        f = v.group.field
        if f == "q":
            deps[i], init[i] = [q_idx[v.index]], [q0_idx[v.index]]
        elif f == "qd":
            deps[i], init[i] = [qd_idx[v.index]], [qd0_idx[v.index]]
        elif f == "qdd":
            deps[i], init[i] = q_idx + qd_idx + in_idx, q0_idx + qd0_idx + in_idx + dyn
        elif f in ("p_tip", "quat_tip"):
            deps[i], init[i] = q_idx, q0_idx
        elif f == "v_tip":
            deps[i], init[i] = q_idx + qd_idx, q0_idx + qd0_idx
    assert len(deps) == sum(1 for v in variables if v.causality == "output") and n >= 1
    return deps, init, q_idx, qd_idx


def identity_attributes(name: str, n: int, now: str) -> list[str]:
    """The lines of the <fmiModelDescription> attributes both FMI versions share (what the
    model is, who made it, when), `now` being the generation time (`_now()`)."""
    version = package_version()
    return [
        f'  description={quoteattr(f"{name}: SOA rigid-body dynamics, {n} joints")}',
        f'  author={quoteattr(AUTHOR)} version={quoteattr(version)}',
        f'  copyright={quoteattr(f"Copyright {now[:4]} {AUTHOR}")} license={quoteattr(LICENSE)}',
        f'  generationTool={quoteattr(f"soacosim {version}")} generationDateAndTime="{now}"',
    ]


def unit_definitions(units: list[str]) -> list[str]:
    """<UnitDefinitions> of `units` (the same element in FMI 2.0 and 3.0)."""
    out = ["  <UnitDefinitions>"]
    for u in units:
        attrs = "".join(f' {a}="{e}"' for a, e in zip(("kg", "m", "s", "rad"), UNITS[u],
                                                       strict=True) if e)
        disp = ""
        if u in DISPLAY_UNITS:
            dname, factor = DISPLAY_UNITS[u]
            disp = f'<DisplayUnit name={quoteattr(dname)} factor="{_xml_real(factor)}"/>'
        out.append(f"    <Unit name={quoteattr(u)}><BaseUnit{attrs}/>{disp}</Unit>")
    out.append("  </UnitDefinitions>")
    return out


def log_categories() -> list[str]:
    """<LogCategories>: the categories the binary accepts (the same in both versions)."""
    return (["  <LogCategories>"]
            + [f'    <Category name="{cat}" description={quoteattr(desc)}/>'
               for cat, desc in LOG_CATEGORIES]
            + ["  </LogCategories>"])


def robot_annotation(spec: dict[str, Any], indent: str) -> list[str]:
    """The soacosim <Tool> annotation: the robot fingerprint `fmu info` shows."""
    fp = fingerprint(spec)
    return [
        f'{indent}<Tool name="soacosim">',
        f'{indent}  <Robot name={quoteattr(fp["name"])} dof="{len(spec["joint_types"])}" '
        f'fingerprint="{fp["robot"]}" geometry="{fp["geometry"]}" '
        f'parameters="{fp["parameters"]}"/>',
        f"{indent}</Tool>",
    ]


def _header(spec: dict[str, Any], guid: str, sources: bool) -> list[str]:
    """From the XML declaration to the <CoSimulation> element."""
    name = model_name(spec)
    source_files = ""
    if sources:
        from .crossbuild import COMPILED_SOURCES
        source_files = ("<SourceFiles>" + "".join(f'<File name="{f}"/>' for f in
                                                  COMPILED_SOURCES) + "</SourceFiles>")
    common = ('canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
              'providesDirectionalDerivative="true" canNotUseMemoryManagementFunctions="true"')
    return [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(name)} guid="{guid}"',
        *identity_attributes(name, len(spec["joint_types"]), _now()),
        '  variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <ModelExchange modelIdentifier="{MODEL_IDENTIFIER}" '
        f'completedIntegratorStepNotNeeded="false" {common}>{source_files}</ModelExchange>',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
        'canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" '
        f'maxOutputDerivativeOrder="0" {common}>{source_files}</CoSimulation>',
    ]


def _scalar(v: Variable, inner: str, extra: str = "") -> str:
    return (f"    <ScalarVariable name={quoteattr(v.name)} valueReference=\"{v.vr}\" "
            f"causality=\"{v.causality}\" variability=\"{v.group.variability}\"{extra} "
            f"description={quoteattr(v.description)}>{inner}</ScalarVariable>")


def _limits(v: Variable) -> str:
    """min / max attributes (Variable.bounds)."""
    return "".join(f' {a}="{x}"' for a, x in zip(("min", "max"), v.bounds, strict=True)
                   if x is not None)


def unit_of(v: Any) -> str | None:
    """The unit of an fmpy model variable: its own `unit`, else its declared type's (FMI
    3.0 descriptions, ours among them, put units on types in <TypeDefinitions>)."""
    return v.unit or getattr(getattr(v, "declaredType", None), "unit", None)


def _scalar_variable(v: Variable, starts: dict[str, list[float]], q_idx: list[int],
                     qd_idx: list[int]) -> str:
    """One <ScalarVariable> of the table."""
    g = v.group
    if g.type == "Integer":
        return _scalar(v, f'<Integer start="{int(starts[g.field][v.index])}"{_limits(v)}/>',
                       ' initial="exact"')
    unit = f' unit={quoteattr(v.unit)}' if v.unit else ""
    if v.unit in QUANTITIES:
        unit = f' quantity="{QUANTITIES[v.unit]}"' + unit
    if v.unit in DISPLAY_UNITS:
        unit += f' displayUnit="{DISPLAY_UNITS[v.unit][0]}"'
    if v.alias:
        return _scalar(v, f"<Real{unit}/>", "")
    if g.causality == "input":
        return _scalar(v, f'<Real start="0.0"{unit}/>')
    if g.causality == "output":
        deriv = ""
        if g.field == "qd":
            deriv = f' derivative="{q_idx[v.index]}"'
        elif g.field == "qdd":
            deriv = f' derivative="{qd_idx[v.index]}"'
        return _scalar(v, f"<Real{unit}{deriv}/>", ' initial="calculated"')
    start = _xml_real(starts[g.field][v.index])
    return _scalar(v, f'<Real start="{start}"{unit}{_limits(v)}/>', ' initial="exact"')


def _model_structure(variables: list[Variable], deps: dict[int, list[int]],
                     init: dict[int, list[int]], qd_idx: list[int], n: int) -> list[str]:
    """<ModelStructure>: outputs, derivatives and initial unknowns by XML index. Direct
    dependencies (notes section 4): q and qd are states; qdd depends on everything, the
    tip outputs on the states only."""
    primary = {(v.vr, v.type): i + 1 for i, v in enumerate(variables) if not v.alias}
    qdd_idx = [primary[(GROUP["qdd"].id * VR_BLOCK + k, "Real")] for k in range(n)]

    def unknowns(indices: list[int], table: dict[int, list[int]]) -> list[str]:
        return [f'      <Unknown index="{i}" dependencies="{_deps(table[i])}"/>'
                for i in indices]

    return ["  <ModelStructure>", "    <Outputs>", *unknowns(sorted(deps), deps),
            "    </Outputs>", "    <Derivatives>",
            *unknowns(sorted(qd_idx) + sorted(qdd_idx), deps),
            "    </Derivatives>", "    <InitialUnknowns>", *unknowns(sorted(init), init),
            "    </InitialUnknowns>", "  </ModelStructure>"]


def model_description(spec: dict[str, Any], guid: str, *, sources: bool = True) -> str:
    """modelDescription.xml (FMI 2.0, co-simulation and model exchange)."""
    n = len(spec["joint_types"])
    variables = expand(spec["joint_types"], spec.get("joint_names"), spec.get("link_names"))
    starts = parameter_starts(spec)
    deps, init, q_idx, qd_idx = _dependencies(spec, variables)
    out = [
        *_header(spec, guid, sources),
        *unit_definitions(sorted({v.unit for v in variables if v.unit})),
        *log_categories(),
        f'  <DefaultExperiment startTime="0" stopTime="10" tolerance="{DEFAULT_TOLERANCE!r}" '
        'stepSize="0.001"/>',
        "  <VendorAnnotations>", *robot_annotation(spec, "    "), "  </VendorAnnotations>",
        "  <ModelVariables>",
        *(_scalar_variable(v, starts, q_idx, qd_idx) for v in variables),
        '    <ScalarVariable name="dof" valueReference="0" causality="local" '
        'variability="constant" initial="exact" description="Number of joints (fixed by '
        f'this description)"><Integer start="{n}"/></ScalarVariable>',
        "  </ModelVariables>",
        *_model_structure(variables, deps, init, qd_idx, n),
        "</fmiModelDescription>", "",
    ]
    return "\n".join(out)


# ---------------------------------------------------------------------- icon, docs
def zero_pose_points(spec: dict[str, Any]) -> list[tuple[float, float, float]]:
    """Base, every joint origin and the flange at q = 0 (world), from the joint frames."""
    d = spec["description"]
    n = len(spec["joint_types"])
    R_joint, p_joint = _flat(d["R_joint"]), _flat(d["p_joint"])
    R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    o = [0.0, 0.0, 0.0]
    pts = [tuple(o)]

    def mul(A: list[float], B: list[float]) -> list[float]:
        return [sum(A[3 * i + k] * B[3 * k + j] for k in range(3)) for i in range(3)
                for j in range(3)]

    def apply(A: list[float], x: list[float]) -> list[float]:
        return [sum(A[3 * i + k] * x[k] for k in range(3)) for i in range(3)]

    for k in range(n):
        dp = apply(R, p_joint[3 * k:3 * k + 3])
        o = [o[i] + dp[i] for i in range(3)]
        R = mul(R, R_joint[9 * k:9 * k + 9])
        pts.append(tuple(o))
    dp = apply(R, _flat(d["p_tip"]))
    pts.append(tuple(o[i] + dp[i] for i in range(3)))
    return pts  # type: ignore[return-value]


def icon_png(spec: dict[str, Any], size_px: int = 200) -> bytes:
    """model.png: the robot's zero pose drawn from its kinematics (an oblique view)."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    pts = zero_pose_points(spec)
    # Oblique projection: x to the right, z up, y receding at 30 degrees.
    c, s_ = math.cos(math.radians(30)), math.sin(math.radians(30))
    u = [p[0] - 0.5 * p[1] * c for p in pts]
    w = [p[2] - 0.5 * p[1] * s_ for p in pts]
    fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    ax = fig.add_axes((0.05, 0.05, 0.9, 0.9))
    span = max(max(u) - min(u), max(w) - min(w), 1e-6)
    ax.plot([min(u) - 0.15 * span, max(u) + 0.15 * span], [0, 0], color="0.5", lw=3)
    ax.plot(u, w, color="#e07b00", lw=6, solid_capstyle="round")
    ax.plot(u[1:-1], w[1:-1], "o", color="#333333", ms=6)
    ax.plot(u[-1:], w[-1:], "s", color="#1f5fa8", ms=6)
    ax.set_aspect("equal")
    ax.set_xlim(min(u) - 0.15 * span, max(u) + 0.15 * span)
    ax.set_ylim(min(min(w), 0) - 0.1 * span, max(w) + 0.15 * span)
    ax.axis("off")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return buf.getvalue()


def documentation_html(spec: dict[str, Any], guid: str, icon: bytes | None) -> str:
    """documentation/index.html: self-contained (no external references)."""
    n = len(spec["joint_types"])
    variables = expand(spec["joint_types"], spec.get("joint_names"), spec.get("link_names"))
    starts = parameter_starts(spec)
    fp = fingerprint(spec)
    name = escape(model_name(spec))
    rows = []
    for v in variables:
        g = v.group
        start = ""
        if g.causality == "parameter" and not v.alias:
            x = starts[g.field][v.index]
            start = str(int(x)) if g.type == "Integer" else _xml_real(x)
        caus = v.causality + (" (alias)" if v.alias else "")
        rows.append(f"<tr><td><code>{escape(v.name)}</code></td><td>{caus}</td>"
                    f"<td>{g.variability}</td><td>{escape(v.unit)}</td><td>{start}</td>"
                    f"<td>{escape(v.description)}</td></tr>")
    prov = spec.get("provenance") or {}
    prov_html = "".join(f"<dt>{escape(str(k))}</dt><dd>{escape(str(t))}</dd>"
                        for k, t in prov.items()) or "<dd>not stated by the robot's source</dd>"
    img = ""
    if icon:
        img = ('<img alt="the robot at q = 0" src="data:image/png;base64,'
               + base64.b64encode(icon).decode() + '"/>')
    joints = "".join(f"<li>{escape(jn)} ({jt})</li>" for jn, jt in zip(
        spec.get("joint_names") or [f"joint {k + 1}" for k in range(n)],
        spec["joint_types"], strict=True))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"/><title>{name}: soacosim robot FMU</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:1em auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px;
font-size:90%;vertical-align:top}}code{{white-space:nowrap}}</style></head><body>
<h1>{name}</h1>
{img}
<p>An FMI 2.0 co-simulation and model-exchange FMU of a serial robot with {n} joints,
generated by soacosim {escape(package_version())}. GUID <code>{guid}</code>; robot
fingerprint <code>{fp['robot']}</code> (geometry <code>{fp['geometry']}</code>, parameters
<code>{fp['parameters']}</code>).</p>
<ol>{joints}</ol>
<h2>Equations</h2>
<p>Rigid-body dynamics by the Spatial Operator Algebra (Rodriguez, Jain, Kreutz-Delgado;
Yildiz 2014, chapter 3), evaluated by the O(n) articulated-body forward dynamics:</p>
<p><code>M(q) qdd + C(q, qd) + viscous &middot; qd + coulomb &middot; sign(qd) =
tau &minus; J(q)<sup>T</sup> f_tip</code> (eq. 3.42), with M including each joint's
armature on its diagonal, gravity entering as the base acceleration &minus;g, and
<code>f_tip = [moment_tip; force_tip]</code> the wrench the flange exerts on its
environment (world axes, moment about the flange origin). States x = [q, qd],
der(x) = [qd, qdd].</p>
<p>Co-simulation: <code>fmi2DoStep(t, H)</code> takes floor(H / h) classical RK4 steps of
h = <code>h_internal</code> (inputs held), then one shorter step for the remainder; more
than <code>max_substeps</code> substeps fail with fmi2Error. Flange outputs:
<code>p_tip</code>, <code>quat_tip</code> = [w, x, y, z] (w &ge; 0),
<code>omega_tip</code>, <code>velocity_tip</code> (eq. 3.18).</p>
<p>Limits: a joint outside [q_min, q_max], |qd| &gt; qd_max or |tau| &gt; tau_max is an
excursion; <code>range_policy</code> 0 ignores it, 1 logs it once per excursion (category
logLimits, status OK), 2 returns fmi2Warning, 3 fmi2Error.</p>
<h2>Variables</h2>
<p>Every parameter's default is its start value in modelDescription.xml; the binary reads
the start values from there, so an edited start is honoured.</p>
<table><tr><th>name</th><th>causality</th><th>variability</th><th>unit</th>
<th>start</th><th>description</th></tr>
{chr(10).join(rows)}
</table>
<h2>Data provenance</h2>
<dl>{prov_html}</dl>
<h2>Licenses</h2>
<p>soacosim: BSD-3-Clause. The source code in <code>sources/</code> includes the Eigen
headers, under the Mozilla Public License 2.0 (MPL-2.0), and the FMI 2.0 headers
(2-Clause BSD); see <code>sources/LICENSES.txt</code>.</p>
</body></html>
"""


def _zip_entry(z: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o100644 << 16  # regular file, rw-r--r--
    z.writestr(info, data)


def write_fmu(spec: dict[str, Any], binaries: dict[str, str | os.PathLike[str]],
              path: str | os.PathLike[str], *,
              sources: str | os.PathLike[str] | None = None) -> Path:
    """Pack modelDescription.xml, the generic binaries (FMI 2.0 platform folder -> library
    file), resources/robot.txt, model.png, documentation/ and, given `sources` (the
    sources.zip of fmu/crossbuild.py), a source FMU's sources/ into `path`. Written to a
    temporary file beside `path` and renamed: nothing is left behind on failure."""
    if isinstance(binaries, (str, os.PathLike)):  # one linux64 library (the old form)
        binaries = {"linux64": binaries}
    for platform, binary in binaries.items():
        if platform not in PLATFORM_SUFFIX:
            raise ValueError(f"unknown FMI 2.0 platform {platform!r} "
                             f"(known: {', '.join(PLATFORM_SUFFIX)})")
        if not Path(binary).is_file():
            raise FileNotFoundError(f"FMU binary for {platform} not found: {binary}")
    if sources is not None and not Path(sources).is_file():
        raise FileNotFoundError(f"FMU sources not found: {sources}")
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory: give the .fmu file to write")
    guid, res = resource_text(spec)
    xml = model_description(spec, guid, sources=sources is not None)
    icon = icon_png(spec)
    doc = documentation_html(spec, guid, icon)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp",
                                    dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            _zip_entry(z, "modelDescription.xml", xml.encode())
            _zip_entry(z, "model.png", icon)
            for platform, binary in sorted(binaries.items()):
                _zip_entry(z, f"binaries/{platform}/{MODEL_IDENTIFIER}"
                              f"{PLATFORM_SUFFIX[platform]}", Path(binary).read_bytes())
            _zip_entry(z, f"resources/{RESOURCE_NAME}", res.encode())
            _zip_entry(z, "documentation/index.html", doc.encode())
            if spec.get("source"):  # where the robot came from (URDF file, tip, locks)
                _zip_entry(z, "resources/source.json",
                           (json.dumps(spec["source"], indent=1) + "\n").encode())
            if sources is not None:
                with zipfile.ZipFile(sources) as src:
                    for name in sorted(src.namelist()):
                        if not name.endswith("/"):
                            _zip_entry(z, "sources/" + name, src.read(name))
        os.chmod(tmp, 0o644 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def file_identity(path: str | os.PathLike[str]) -> tuple[Any, ...]:
    """What tells one version of a file from another within a process: its resolved path,
    device, inode, size and modification time (a rebuilt or replaced file differs in at
    least one: soacosim writes an FMU under a temporary name and renames it, a new inode;
    only a same-size rewrite in place within the file system's timestamp resolution, a
    few ms, would look the same). Key of the per-process caches of what is read from an
    FMU."""
    st = os.stat(path)
    return (os.path.realpath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def remembered(cache: dict[tuple[Any, ...], Any], path: str | os.PathLike[str],
               read: Any, size: int = 16) -> Any:
    """`read(path)`, remembered in `cache` by the file's identity: a study or sweep opens
    the same FMU in every run, and reading its description again costs more than a
    native run's setup. What is returned is shared between the callers: read-only."""
    key = file_identity(path)
    if key not in cache:
        if len(cache) >= size:
            cache.clear()
        cache[key] = read(path)
    return cache[key]


_FINGERPRINTS: dict[tuple[Any, ...], Any] = {}


def read_fingerprint(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The robot fingerprint of an FMU (its VendorAnnotations), None when it has none."""
    found = remembered(_FINGERPRINTS, path, _read_fingerprint)
    return None if found is None else dict(found)


def _read_fingerprint(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(path) as z:
        try:
            root = ET.fromstring(z.read("modelDescription.xml"))
        except ET.ParseError as exc:
            raise ValueError(f"{path}: modelDescription.xml is not well-formed XML: {exc}"
                             ) from None
    for tool in root.iter("Tool"):
        if tool.get("name") == "soacosim":
            robot = tool.find("Robot")
            if robot is not None:
                return {"name": robot.get("name"), "dof": int(robot.get("dof", "0")),
                        "robot": robot.get("fingerprint"), "geometry": robot.get("geometry"),
                        "parameters": robot.get("parameters")}
    return None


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
        "velocity_limits": [float(link.get("velocity_limit", math.inf)) for link in links],
        "torque_limits": [float(link.get("torque_limit", math.inf)) for link in links],
        "provenance": dict(doc.get("provenance") or {}),
    }


def readable_fmu(path: str | Path, what: str = "FMU") -> Path:
    """`path` as a Path if it is an FMU archive with a modelDescription.xml; otherwise
    ValueError naming `what` (a flag or field) and the file."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{what} {p}: no such file")
    if p.is_dir():
        raise ValueError(f"{what} {p}: is a directory, not an .fmu file")
    try:
        with zipfile.ZipFile(p) as z:
            if "modelDescription.xml" not in z.namelist():
                raise ValueError(f"{what} {p}: not an FMU (the archive has no "
                                 "modelDescription.xml)")
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"{what} {p}: not an FMU (not a zip archive: {exc})") from None
    return p
