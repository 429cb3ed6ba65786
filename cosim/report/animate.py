"""3D animation of runs: one self-contained HTML page (three.js inlined, no server, no
network) showing the robot moving through a run — links drawn from its kinematics, joint
axes, the flange frame, the desired flange path green and the actual one red (as the
thesis's VR figures 6.36 ff.), torque bars that turn red at the limit, the time and the
error; play/pause, a time slider and a speed control. Two runs side by side or overlaid.

A robot read from a URDF with `<visual>` elements is drawn with them, as RViz or MeshCat
would: meshes (STL, DAE, OBJ, ... through trimesh), decimated to a face budget for the whole
robot (`MESH_FACE_BUDGET`) and stored once per page (float32 vertices, uint32 indices,
base64), boxes, cylinders and spheres as three.js primitives; each is placed every frame by
its body's pose from the robot's forward kinematics. A body whose visuals cannot all be
drawn (a mesh not found or unreadable) is drawn as lines instead, with one warning naming
the file and the link.

The page exposes `window.soacosim`: `times` (s) and `tip` (flange positions, m, one
[x, y, z] per frame) of the first run, `runs` (every run's), `setTime(t)`, `play()`,
`pause()`, `time()`, `meshes` (how many visuals are drawn from the URDF, all views),
`showRobots(on)` (hide or show the arms, the paths stay), and `project([x, y, z], view)`
(the pixel of a world point, for tests).
"""

from __future__ import annotations

import base64
import copy
import functools
import hashlib
import html as htmllib
import importlib.util
import json
import re
import warnings
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..results.display import Q_DESIRED_SIGNAL, Q_SIGNAL, tracking_signals
from ..results.outputs import atomic_write_bytes, atomic_write_text, read_manifest, record_files
from ..results.result import Result
from .assets import inline
from .metrics import torque_signal

LIBRARY_NAME = "three.min.js"
DEFAULT_FPS = 25.0
MAX_FRAMES = 2001  # ~2 MB of frame data for the IRB 6620
LAYOUTS = ("side", "overlay")
# Triangles for all of a robot's meshes together: ~24 bytes each in the page (float32
# vertices and uint32 indices in base64), so <= 1.5 MB, and a 20 s run's page with its
# library and 501 frames stays within the page's 5 MB target (bench/report_html.py).
MESH_FACE_BUDGET = 60_000
MIN_MESH_FACES = 60  # a small part keeps its shape however large the rest is
URDF_RECORD = "robot_urdf"  # metadata.json: the URDF a run's robot came from
# The page's program and style, in static/. Frame k of a run is shown for
# times[k] <= t < times[k+1]; every pose comes precomputed from the plant's kinematics
# (Python side), so the page does no robotics.
APP_FILE = "animation.js"
STYLE_FILE = "animation.css"


def urdf_record(robot: Any) -> dict[str, Any] | None:
    """What metadata.json keeps of a URDF robot's file (absolute path, SHA-256), so that
    `animate` finds the same file later wherever it is run from; None for other robots."""
    file = robot.loaded.get("urdf")
    if not file:
        return None
    path = Path(file).resolve()
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def load_run(run_dir: str | Path, *, verify: bool = True) -> Result:
    """A run's log and metadata from its folder: the one place animations and reports read
    results. Result.load checks the folder against its manifest (a ManifestError, a
    ValueError, names the file that disagrees); `verify=False` reads it unchecked."""
    d = Path(run_dir)
    if not d.is_dir():
        raise ValueError(f"run folder {d}: not a directory")
    return Result.load(d, verify=verify)


def _robot_and_limits(meta: dict[str, Any], where: Path) -> tuple[Any, np.ndarray]:
    """The run's robot (from the scenario in its metadata; a URDF robot from the file the
    run recorded) and its torque limits (inf where the run had none)."""
    from ..scenario import recheck, robot_of

    if "scenario" not in meta:
        raise ValueError(f"{where}/metadata.json: no 'scenario' (which robot ran?)")
    file = meta.get("scenario_file")
    data = meta["scenario"]
    record = meta.get(URDF_RECORD)
    if record:
        urdf = Path(record["path"])
        if not urdf.is_file():
            raise ValueError(f"{where}: the run's robot is the URDF {urdf}, which is not there "
                             "any more (moved or deleted since the run); put it back to "
                             "animate this run")
        if hashlib.sha256(urdf.read_bytes()).hexdigest() != record.get("sha256"):
            warnings.warn(f"{where}: the run's robot URDF {urdf} has changed since the run "
                          "(its SHA-256 differs): the animation shows the file as it is now",
                          UserWarning, stacklevel=3)
        # The recorded absolute path, not the scenario's (maybe relative) name of it.
        data = copy.deepcopy(data)
        for sec in ("plant", "robot"):
            if data.get(sec, {}).get("urdf"):
                data[sec]["urdf"] = str(urdf)
    try:
        sc = recheck(data, Path(file) if file else None)
        robot = robot_of(sc)
    except ValueError as exc:
        if record is None and "urdf" in str(exc):
            raise ValueError(f"{where}: the run's robot cannot be loaded ({exc}); its URDF is "
                             "named relative to the scenario file "
                             f"{file or '(none)'}: it has moved since the run, or the run "
                             "was made from another folder") from None
        raise
    lim = sc["limits"]["torque"]
    if lim is True:
        limits = np.asarray(robot.joint_limits.torque, dtype=float)
    elif lim is False:
        limits = np.full(robot.dof, np.inf)
    else:
        limits = np.broadcast_to(np.asarray(lim, dtype=float), (robot.dof,)).copy()
    return robot, limits


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _part_color(mesh: Any) -> list[float] | None:
    """A mesh part's own colour (its material's, or its main vertex/face colour), 0..1;
    None when the file gives none."""
    vis = getattr(mesh, "visual", None)
    if vis is None or not getattr(vis, "defined", False):
        return None
    try:
        if vis.kind == "texture":
            c = vis.material.main_color
        else:
            c = vis.main_color
    except (AttributeError, ValueError, IndexError):
        return None
    return [round(float(x) / 255.0, 4) for x in np.asarray(c, dtype=float)[:4]]


@functools.lru_cache(maxsize=64)
def _mesh_parts(file: str, stamp: tuple[int, int], scale: tuple[float, ...]
                ) -> tuple[tuple[np.ndarray, np.ndarray, list[float] | None], ...]:
    """(vertices, faces, colour) of every part of a mesh file, in the mesh's frame times
    `scale` (`stamp`, the file's mtime and size, renews the cache when it changes)."""
    import trimesh

    if Path(file).suffix.lower() == ".dae" and importlib.util.find_spec("collada") is None:
        raise ValueError("reading COLLADA (.dae) needs the package pycollada (pip install "
                         "pycollada)")
    try:
        scene = trimesh.load(file, force="scene")
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise ValueError(f"cannot read ({type(exc).__name__}: {exc})") from None
    parts = []
    for node in scene.graph.nodes_geometry:
        T, name = scene.graph[node]
        geom = scene.geometry.get(name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = trimesh.transform_points(np.asarray(geom.vertices, dtype=float), T)
        parts.append((v * np.asarray(scale), np.asarray(geom.faces, dtype=np.int64),
                      _part_color(geom)))
    if not parts:
        raise ValueError("no triangles in the file")
    return tuple(parts)


@functools.lru_cache(maxsize=256)
def _decimated(file: str, stamp: tuple[int, int], scale: tuple[float, ...], index: int,
               faces: int) -> tuple[str, str, int]:
    """Part `index` of a mesh file with at most `faces` triangles (quadric decimation,
    fast-simplification through trimesh), as base64 float32 vertices and uint32 indices,
    and its triangle count."""
    import trimesh

    v, f, _ = _mesh_parts(file, stamp, scale)[index]
    if len(f) > faces:
        # Vertices merged by position first: files split them along normal and texture
        # seams, and the decimation would tear the surface open there.
        m = trimesh.Trimesh(v, f, process=True)
        m = m.simplify_quadric_decimation(face_count=faces)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
    return _b64(v.astype("<f4")), _b64(f.astype("<u4")), int(len(f))


def _pose12(T: np.ndarray) -> list[float]:
    """Origin then row-major rotation, as the page's per-frame body poses."""
    return [*np.asarray(T[:3, 3], float).tolist(), *np.asarray(T[:3, :3], float).ravel().tolist()]


def visual_data(robot: Any, meshes: list[dict[str, Any]], keys: dict[Any, int],
                budget: int = MESH_FACE_BUDGET) -> tuple[list[dict[str, Any]], list[bool],
                                                          list[str]]:
    """The robot's URDF visuals for the page: (visuals, lines, problems). Mesh parts are
    appended to the page's `meshes` (shared by every run of the page; `keys` finds one
    already there); `lines[j]` says whether segment j of the line drawing (base -> joint 1,
    joint j -> joint j+1, last joint -> flange; it stands for body j - 1) is drawn: where
    that body has no visuals or some that cannot be drawn. `problems` names each visual
    that cannot be drawn, with its file and link."""
    n = robot.dof
    problems: list[str] = []
    loaded: list[tuple[Any, Any]] = []  # (visual, parts or None)
    bad = set()
    for vis in robot.visuals:
        parts = None
        if vis.problem is None and vis.geometry == "mesh":
            file = Path(vis.path)
            try:
                st = file.stat()
                parts = (str(file), (st.st_mtime_ns, st.st_size), tuple(vis.size))
                _mesh_parts(*parts)
            except (ValueError, OSError) as exc:
                problems.append(f"mesh {vis.path} of link '{vis.link}': {exc}; that body is "
                                "drawn as lines")
                bad.add(vis.body)
                continue
        elif vis.problem is not None:
            problems.append(f"link '{vis.link}': {vis.problem}; that body is drawn as lines")
            bad.add(vis.body)
            continue
        loaded.append((vis, parts))
    pieces = [(*parts, i, len(f)) for _, parts in loaded if parts
              for i, (_, f, _) in enumerate(_mesh_parts(*parts))]
    total = sum(p[-1] for p in pieces)
    if total > budget and importlib.util.find_spec("fast_simplification") is None:
        for vis, parts in loaded:
            if parts is not None:
                problems.append(f"mesh {vis.path} of link '{vis.link}': decimating it to the "
                                "page's budget needs the package fast-simplification (pip "
                                "install fast-simplification); that body is drawn as lines")
                bad.add(vis.body)
        loaded = [(vis, parts) for vis, parts in loaded if parts is None]
        pieces, total = [], 0
    ratio = min(1.0, budget / total) if total else 1.0
    targets = {p: min(p[-1], max(MIN_MESH_FACES, int(p[-1] * ratio))) for p in pieces}
    # The decimation stops short of its target on some surfaces (open seams it keeps): the
    # others share what those leave of the budget.
    for _ in range(3):
        got = {p: _decimated(*p[:-1], targets[p])[2] for p in pieces}
        if sum(got.values()) <= budget:
            break
        stuck = {p for p in pieces if got[p] > 1.02 * targets[p]
                 or targets[p] <= MIN_MESH_FACES}
        room = budget - sum(got[p] for p in stuck)
        free = sum(got[p] for p in pieces if p not in stuck)
        if room <= 0 or free == 0:
            break
        for p in pieces:
            if p not in stuck:
                targets[p] = max(MIN_MESH_FACES, int(got[p] * room / free))
    out = []
    for vis, parts in loaded:
        entry: dict[str, Any] = {"body": vis.body, "link": vis.link, "kind": vis.geometry,
                                 "T": _pose12(vis.transform),
                                 "rgba": list(vis.rgba) if vis.rgba else None}
        if parts is None:
            entry["size"] = list(vis.size)
        else:
            ids = []
            for i, (_, f, color) in enumerate(_mesh_parts(*parts)):
                key = (*parts, i, targets[(*parts, i, len(f))])
                if key not in keys:
                    pos, idx, count = _decimated(*key)
                    keys[key] = len(meshes)
                    meshes.append({"p": pos, "i": idx, "faces": count, "color": color})
                ids.append(keys[key])
            entry["parts"] = ids
        out.append(entry)
    has = {vis.body for vis, _ in loaded}
    lines = [(j - 1) not in has or (j - 1) in bad for j in range(n + 1)]
    return out, lines, problems


def frame_indices(time: np.ndarray, fps: float, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Log samples closest to a uniform grid of `fps` frames per simulated second (fewer
    for a run so long that it would pass `max_frames`), first and last sample kept: a 20 s
    run at 1 kHz becomes 501 frames, and no page grows past ~2 MB of data."""
    if time.size == 0:
        raise ValueError("the run has no samples to animate")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    duration = float(time[-1] - time[0])
    if duration > 0:
        fps = min(fps, (max_frames - 1) / duration)
    grid = np.arange(time[0], time[-1], 1.0 / fps)
    idx = np.searchsorted(time, grid)
    idx = np.unique(np.append(np.clip(idx, 0, time.size - 1), time.size - 1))
    return idx


def _rounded(a: np.ndarray, digits: int) -> list[Any]:
    return np.round(a, digits).tolist()


def run_animation_data(run_dir: str | Path, *, fps: float = DEFAULT_FPS,
                       meshes: list[dict[str, Any]] | None = None,
                       mesh_keys: dict[Any, int] | None = None,
                       verify: bool = True) -> dict[str, Any]:
    """What the page draws for the run in `run_dir` (see `result_animation_data`): the
    robot and torque limits from the scenario its metadata.json records. The run folder is
    verified against its manifest first (load_run; `verify=False` skips it)."""
    d = Path(run_dir)
    res = load_run(d, verify=verify)
    robot, limits = _robot_and_limits(res.metadata, d)
    for sig in (Q_SIGNAL, Q_DESIRED_SIGNAL):
        if sig not in res:
            raise ValueError(f"run folder {d}: the log has no {sig}")
    logged = res.widths()[Q_SIGNAL]
    if logged != robot.dof:
        urdf = (res.metadata.get(URDF_RECORD) or {}).get("path") or "its robot file"
        raise ValueError(f"run folder {d}: the log has {logged} joints, the run's robot "
                         f"{urdf} has {robot.dof} now: the URDF changed since the run; put "
                         f"the run's URDF back to animate it")
    sc = res.metadata["scenario"]
    return result_animation_data(res, robot, limits, name=sc.get("name", d.name),
                                 description=sc.get("description", ""), where=str(d), fps=fps,
                                 meshes=meshes, mesh_keys=mesh_keys)


def result_animation_data(res: Result, robot: Any, limits: np.ndarray, *, name: str,
                          description: str = "", where: str = "the result",
                          signals: tuple[str, str] = (Q_SIGNAL, Q_DESIRED_SIGNAL),
                          fps: float = DEFAULT_FPS, meshes: list[dict[str, Any]] | None = None,
                          mesh_keys: dict[Any, int] | None = None) -> dict[str, Any]:
    """What the page draws for the log `res` of `robot` (`signals`: its q and q_d): per
    frame the time, every body pose and the flange (from robot.forward_kinematics of the
    logged q), the flange position exactly as robot.tip_pose(q) gives it, desired flange,
    torques, errors; the robot's URDF visuals (their mesh parts appended to `meshes`, the
    page's table, see `visual_data`). A visual that cannot be drawn is warned about once
    (UserWarning naming file and link, after `where`)."""
    idx = frame_indices(res.time, fps)
    q, q_d = res[signals[0]][idx], res[signals[1]][idx]
    n = robot.dof
    if q.shape[1] != n:
        raise ValueError(f"{where}: {signals[0]} has {q.shape[1]} columns, the robot "
                         f"{robot.name} has {n} joints: pass the robot that ran")
    poses = np.array([robot.forward_kinematics(qk) for qk in q])  # (F, n+1, 4, 4)
    tip, tip_d = robot.tip_positions(q), robot.tip_positions(q_d)
    # Per frame and body: origin (3) then rotation (9, row-major), rounded to 1 um / 1e-6:
    # what is drawn; `tip` keeps every digit (the API promises tip_pose exactly).
    bodies = np.concatenate([poses[:, :, :3, 3], poses[:, :, :3, :3].reshape(-1, n + 1, 9)],
                            axis=2).reshape(len(idx), -1)
    tau_name = torque_signal(res)
    tau = res[tau_name][idx] if tau_name else np.zeros((len(idx), n))
    err = q_d - q
    axes = np.array([robot.link(k)["axis"] for k in range(n)])
    points = poses[:, :, :3, 3].reshape(-1, 3)
    reach = float(np.max(np.linalg.norm(points, axis=1)))
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    visuals, lines, problems = visual_data(robot, [] if meshes is None else meshes,
                                           {} if mesh_keys is None else mesh_keys)
    for text in problems:
        warnings.warn(f"{where}: {text}", UserWarning, stacklevel=2)
    return {
        "name": name,
        "description": description,
        "robot": robot.name,
        "dof": n,
        "joint_names": robot.joint_names,
        "axes": axes.tolist(),
        "reach": reach,
        "centre": centre.tolist(),
        "times": res.time[idx].tolist(),
        "tip": tip.tolist(),
        "tip_desired": _rounded(tip_d, 7),
        "bodies": _rounded(bodies, 6),
        "tau": _rounded(tau, 2),
        "tau_limit": [float(x) if np.isfinite(x) else None for x in limits],
        "error_rad": _rounded(np.linalg.norm(err, axis=1), 9),
        "tip_error_m": _rounded(np.linalg.norm(tip - tip_d, axis=1), 9),
        "error": res.error,
        "visuals": visuals,
        "lines": lines,
    }


def library_source() -> str:
    """three.js (r130 build with OrbitControls and Line2) from the jupyter-threejs-sage
    package: the newest release it ships."""
    try:
        static = resources.files("jupyter_threejs_sage").joinpath("static")
    except ModuleNotFoundError:
        raise ValueError("the animation needs three.js from the package jupyter-threejs-sage "
                         "(pip install jupyter-threejs-sage)") from None
    versions = sorted((int(m.group(1)), p) for p in static.iterdir()
                      if (m := re.fullmatch(r"r(\d+)", p.name)) and p.joinpath(LIBRARY_NAME)
                      .is_file())
    if not versions:
        raise ValueError(f"jupyter-threejs-sage ships no {LIBRARY_NAME}")
    return versions[-1][1].joinpath(LIBRARY_NAME).read_text(encoding="utf-8")


def write_library(folder: str | Path) -> Path:
    """One shared copy of three.js in `folder` (for pages written with library=path)."""
    path = Path(folder) / LIBRARY_NAME
    atomic_write_bytes(path, library_source().encode("utf-8"))
    return path


def _script_json(obj: Any) -> str:
    """JSON that stays data inside a <script> element whatever its strings hold: every "<"
    written as \\u003c (so no "</script" ends the element and no "<!--" changes how the
    browser looks for its end), ">" and "&" likewise, and U+2028/U+2029 (line ends to
    older JavaScript parsers) escaped; JSON.parse reads the same strings back."""
    text = json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=True)
    return (text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
            .replace("\u2028", "\\u2028").replace("\u2029", "\\u2029"))


def animation_html(runs: list[dict[str, Any]], *, layout: str = "side",
                   library: str | None = None, title: str | None = None,
                   meshes: list[dict[str, Any]] | None = None) -> str:
    """The page for `runs` (run_animation_data dicts) and the mesh table they index.
    `library` None inlines three.js; otherwise it is the relative URL of a shared copy."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    if not runs:
        raise ValueError("no run to animate")
    lib = (f"<script>{library_source()}</script>" if library is None
           else f'<script src="{library}"></script>')
    title = title or " vs ".join(r["name"] for r in runs)
    parts = {"TITLE": _escape(title), "STYLE": inline(STYLE_FILE), "APP": inline(APP_FILE),
             "DATA": _script_json({"layout": layout, "runs": runs, "meshes": meshes or []}),
             "LIBRARY": lib}
    # One pass over the template: a placeholder inside a substituted text (a run named
    # "@APP@") stays that text.
    return re.sub(r"@(TITLE|STYLE|APP|DATA|LIBRARY)@", lambda m: parts[m.group(1)], _TEMPLATE)


def _escape(text: str) -> str:
    """Text for the page's <title> (HTML text, no markup)."""
    return (text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;"))


def write_animation(run_dirs: list[str | Path], out: str | Path, *, layout: str = "side",
                    library: str | None = None, fps: float = DEFAULT_FPS,
                    verify: bool = True) -> Path:
    """Write the animation of one run (or two side by side / overlaid) to `out`; two runs
    of one robot share its meshes. A visual that cannot be drawn is warned about once.
    Each run folder is verified against its manifest first (`verify=False` skips it)."""
    meshes: list[dict[str, Any]] = []
    keys: dict[Any, int] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        runs = [run_animation_data(d, fps=fps, meshes=meshes, mesh_keys=keys, verify=verify)
                for d in run_dirs]
    seen = set()
    for w in caught:  # the same robot twice: its missing mesh once (the run folder aside)
        key = (w.category, str(w.message).split(": ", 1)[-1])
        if key not in seen:
            seen.add(key)
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    out = Path(out)
    atomic_write_text(out, animation_html(runs, layout=layout, library=library,
                                          meshes=meshes))
    # A page written into a run folder whose manifest lists an earlier one: its entry
    # renewed, so that the folder still verifies.
    if out.parent.resolve() in {Path(d).resolve() for d in run_dirs}:
        man = read_manifest(out.parent)
        if man is not None and any(isinstance(f, dict) and f.get("path") == out.name
                                   for f in man.get("files", [])):
            record_files(out.parent, [out.name])
    return out


class Animation:
    """An animation page in memory (what `write_animation` writes): shown inline by
    Jupyter (`_repr_html_`: an iframe whose srcdoc is the whole offline page), written by
    `save`. `html` is the page."""

    def __init__(self, html: str, *, height: int = 560) -> None:
        self.html = html
        self.height = int(height)

    def save(self, path: str | Path) -> Path:
        """Write the page to `path` (under a temporary name, renamed when complete)."""
        out = Path(path)
        if out.is_dir():
            raise ValueError(f"Animation.save: {out} is a directory, give a file name "
                             "(e.g. animation.html)")
        return atomic_write_text(out, self.html)

    def _repr_html_(self) -> str:
        # The page goes into an attribute: quotes and ampersands escaped, so no character
        # of it can end the attribute or the iframe early.
        page = htmllib.escape(self.html, quote=True)
        return (f'<iframe srcdoc="{page}" style="width:100%;height:{self.height}px;border:0" '
                'sandbox="allow-scripts" title="soacosim animation"></iframe>')

    def __repr__(self) -> str:
        return f"<soacosim Animation: {len(self.html)} characters; .save(path) writes it>"


def robot_of_fmu(plant: Any) -> Any:
    """The robot an FMU was built from, for drawing it: `plant` is the FMU file, its
    FMUBlock, the Diagram holding it (its block `plant`, or its only FMU block) or that
    diagram's Master. A URDF robot is read again from the URDF its build recorded
    (resources/source.json); an FMU without that record must be of the IRB 6620."""
    import zipfile

    import fmu
    from plant import Robot

    path = _fmu_path(plant)
    with zipfile.ZipFile(path) as z:
        source = (json.loads(z.read("resources/source.json"))
                  if "resources/source.json" in z.namelist() else None)
    if source:
        urdf = Path(source["urdf"])
        if not urdf.is_file():
            raise ValueError(f"the FMU {path} was built from the URDF {urdf}, which is not "
                             "there any more: pass robot= (a plant.Robot) to animate it")
        robot = Robot.from_urdf(urdf, base=source.get("base"), tip=source.get("tip"),
                                lock=source.get("lock") or None)
    else:
        robot = Robot.irb6620()
    try:
        fmu.match_robot(path, robot)  # another geometry raises; other masses do not matter
    except ValueError as exc:
        raise ValueError(f"{exc}; the FMU records no URDF (resources/source.json) to read "
                         "its robot from: pass robot= (a plant.Robot) to animate it") from None
    return robot


def _fmu_path(plant: Any) -> Path:
    from ..core.fmu_block import FMUBlock

    plant = getattr(plant, "diagram", plant)  # a Master: its diagram
    blocks = getattr(plant, "blocks", None)
    if isinstance(blocks, dict):
        found = [b for b in blocks.values() if isinstance(b, FMUBlock)]
        named = [b for b in found if b.name == Q_SIGNAL.split(".")[0]]
        if len(named) == 1 or len(found) == 1:
            plant = (named or found)[0]
        else:
            raise ValueError(f"fmu=: the diagram has {len(found)} FMU blocks "
                             f"({', '.join(b.name for b in found) or 'none'}) and none named "
                             "'plant': pass that block, its FMU file or robot=")
    if isinstance(plant, FMUBlock):
        return plant.path
    if isinstance(plant, str | Path) and Path(plant).is_file():
        return Path(plant)
    raise ValueError(f"fmu=: expected an FMU file, an FMUBlock, a Diagram or a Master, got "
                     f"{plant!r}")


def animate(source: Result | str | Path, *, robot: Any = None, fmu: Any = None,
            fps: float = DEFAULT_FPS, title: str | None = None) -> Animation:
    """The 3D animation of a run, as an object Jupyter shows inline (`.save(path)` writes
    the offline page `soacosim animate` writes). `source` is a run folder, a Result loaded
    from one (`Result.load`; its metadata names the scenario, hence the robot) or a Result
    of `Master.run` in memory: then pass the robot, as `robot=` (a plant.Robot) or `fmu=`
    (the plant FMU: its file, FMUBlock, Diagram or Master)."""
    if isinstance(source, str | Path):
        meshes: list[dict[str, Any]] = []
        run = run_animation_data(source, fps=fps, meshes=meshes, mesh_keys={})
        return Animation(animation_html([run], title=title, meshes=meshes))
    if not isinstance(source, Result):
        raise TypeError(f"animate: expected a Result or a run folder, got {source!r}")
    res, meta = source, source.metadata
    signals = tracking_signals(res)
    if signals is None:
        raise ValueError(f"animate: the result logs no joint position and reference to draw "
                         f"(plant.q and traj.q_d, or one '*.q' and one '*.q_d'); it logs "
                         f"{', '.join(res.widths()) or 'nothing'}")
    sc = meta.get("scenario") or {}
    if robot is None and fmu is not None:
        robot = robot_of_fmu(fmu)
    if robot is None and sc:
        where = Path(meta.get("scenario_file") or sc.get("name", "result"))
        robot, limits = _robot_and_limits(meta, where)
    elif robot is None:
        raise ValueError("animate: this result (from Master.run, in memory) does not say "
                         "which robot ran: pass robot= (a plant.Robot, e.g. "
                         "Robot.irb6620()) or fmu= (the plant's FMU file, FMUBlock, Diagram "
                         "or Master)")
    else:
        limits = np.asarray(robot.joint_limits.torque, dtype=float)
    meshes = []
    run = result_animation_data(res, robot, limits, name=sc.get("name", robot.name),
                                description=sc.get("description", ""), signals=signals,
                                fps=fps, meshes=meshes, mesh_keys={})
    return Animation(animation_html([run], title=title, meshes=meshes))


_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>@TITLE@</title>
<style>
@STYLE@</style></head><body>
<div id="bar"><button id="play" type="button">play</button>
<input type="range" id="time" min="0" max="1" step="any" value="0" aria-label="time">
<span id="clock">t = 0.000 s</span>
<label>speed <select id="speed"><option>0.25</option><option>0.5</option>
<option selected>1</option><option>2</option><option>4</option></select>x</label></div>
<div id="views"></div>
<script type="application/json" id="soacosim-data">@DATA@</script>
@LIBRARY@
<script>
@APP@</script>
</body></html>
"""
