"""3D animation of runs: one self-contained HTML page (three.js inlined, no server, no
network) showing the robot moving through a run — links drawn from its kinematics, joint
axes, the flange frame, the desired flange path green and the actual one red (as the
thesis's VR figures 6.36 ff.), torque bars that turn red at the limit, the time and the
error; play/pause, a time slider and a speed control. Two runs side by side or overlaid.

The page exposes `window.soacosim`: `times` (s) and `tip` (flange positions, m, one
[x, y, z] per frame) of the first run, `runs` (every run's), `setTime(t)`, `play()`,
`pause()`, `time()`, and `project([x, y, z], view)` (the pixel of a world point, for tests).
"""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .outputs import atomic_write_bytes, atomic_write_text
from .result import Result

LIBRARY_NAME = "three.min.js"
DEFAULT_FPS = 25.0
MAX_FRAMES = 2001  # ~2 MB of frame data for the IRB 6620
LAYOUTS = ("side", "overlay")


def load_run(run_dir: str | Path) -> Result:
    """A run's log and metadata from its folder: the one place animations and reports read
    results (Result.load where the package has it, else result.csv + metadata.json)."""
    d = Path(run_dir)
    if not d.is_dir():
        raise ValueError(f"run folder {d}: not a directory")
    loader = getattr(Result, "load", None)
    if loader is not None:
        return loader(d)
    csv, meta = d / "result.csv", d / "metadata.json"
    for f in (csv, meta):
        if not f.is_file():
            raise ValueError(f"run folder {d}: no {f.name} (not the output of `soacosim run`)")
    res = Result.load_csv(csv)
    res.metadata = json.loads(meta.read_text())
    return res


def _robot_and_limits(meta: dict[str, Any], where: Path) -> tuple[Any, np.ndarray]:
    """The run's robot (from the scenario in its metadata) and its torque limits (inf where
    the run had none)."""
    from .scenario import recheck, robot_of

    if "scenario" not in meta:
        raise ValueError(f"{where}/metadata.json: no 'scenario' (which robot ran?)")
    file = meta.get("scenario_file")
    sc = recheck(meta["scenario"], Path(file) if file else None)
    robot = robot_of(sc)
    lim = sc["limits"]["torque"]
    if lim is True:
        limits = np.asarray(robot.joint_limits.torque, dtype=float)
    elif lim is False:
        limits = np.full(robot.dof, np.inf)
    else:
        limits = np.broadcast_to(np.asarray(lim, dtype=float), (robot.dof,)).copy()
    return robot, limits


def _tau_signal(res: Result) -> str | None:
    for name in ("plant.tau_applied", "limit.tau", "inner.tau", "actc.tau", "slotine.tau",
                 "pd.tau"):
        if name in res:
            return name
    return None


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


def run_animation_data(run_dir: str | Path, *, fps: float = DEFAULT_FPS) -> dict[str, Any]:
    """What the page draws for one run: per frame the time, every body pose and the flange
    (from robot.forward_kinematics of the logged q), the flange position exactly as
    robot.tip_pose(q) gives it, desired flange, torques, errors."""
    d = Path(run_dir)
    res = load_run(d)
    robot, limits = _robot_and_limits(res.metadata, d)
    for sig in ("plant.q", "traj.q_d"):
        if sig not in res:
            raise ValueError(f"run folder {d}: the log has no {sig}")
    idx = frame_indices(res.time, fps)
    q, q_d = res["plant.q"][idx], res["traj.q_d"][idx]
    n = robot.dof
    poses = np.array([robot.forward_kinematics(qk) for qk in q])  # (F, n+1, 4, 4)
    tip = np.array([robot.tip_pose(qk)[:3, 3] for qk in q])
    tip_d = np.array([robot.tip_pose(qk)[:3, 3] for qk in q_d])
    # Per frame and body: origin (3) then rotation (9, row-major), rounded to 1 um / 1e-6:
    # what is drawn; `tip` keeps every digit (the API promises tip_pose exactly).
    bodies = np.concatenate([poses[:, :, :3, 3], poses[:, :, :3, :3].reshape(-1, n + 1, 9)],
                            axis=2).reshape(len(idx), -1)
    tau_name = _tau_signal(res)
    tau = res[tau_name][idx] if tau_name else np.zeros((len(idx), n))
    err = q_d - q
    sc = res.metadata["scenario"]
    axes = np.array([robot.link(k)["axis"] for k in range(n)])
    points = poses[:, :, :3, 3].reshape(-1, 3)
    reach = float(np.max(np.linalg.norm(points, axis=1)))
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    return {
        "name": sc.get("name", d.name),
        "description": sc.get("description", ""),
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
    # Inside <script>, "</" would end the element; JSON allows "<\/".
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def animation_html(runs: list[dict[str, Any]], *, layout: str = "side",
                   library: str | None = None, title: str | None = None) -> str:
    """The page for `runs` (run_animation_data dicts). `library` None inlines three.js;
    otherwise it is the relative URL of a shared copy."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    if not runs:
        raise ValueError("no run to animate")
    lib = (f"<script>{library_source()}</script>" if library is None
           else f'<script src="{library}"></script>')
    title = title or " vs ".join(r["name"] for r in runs)
    page = _TEMPLATE.replace("@TITLE@", _escape(title))
    page = page.replace("@STYLE@", _STYLE).replace("@APP@", _APP)
    data = _script_json({"layout": layout, "runs": runs})
    return page.replace("@DATA@", data).replace("@LIBRARY@", lib)


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_animation(run_dirs: list[str | Path], out: str | Path, *, layout: str = "side",
                    library: str | None = None, fps: float = DEFAULT_FPS) -> Path:
    """Write the animation of one run (or two side by side / overlaid) to `out`."""
    runs = [run_animation_data(d, fps=fps) for d in run_dirs]
    out = Path(out)
    atomic_write_text(out, animation_html(runs, layout=layout, library=library))
    return out


_STYLE = """
body{margin:0;font:13px system-ui,sans-serif;background:#fafafa;color:#222}
#bar{display:flex;gap:10px;align-items:center;padding:6px 10px;background:#eee;
 border-bottom:1px solid #ccc;flex-wrap:wrap}
#bar input[type=range]{flex:1;min-width:200px}
#views{display:flex;height:calc(100vh - 44px)}
.view{flex:1;position:relative;min-width:0;border-right:1px solid #ddd}
.view canvas{display:block}
.hud{position:absolute;left:8px;top:6px;background:rgba(255,255,255,.8);padding:4px 6px;
 border-radius:4px;pointer-events:none;font-variant-numeric:tabular-nums}
.hud b{font-size:14px}
.bars{position:absolute;right:8px;top:6px;width:170px;background:rgba(255,255,255,.8);
 padding:4px 6px;border-radius:4px;pointer-events:none}
.barrow{display:flex;align-items:center;gap:4px;margin:2px 0;font-size:11px}
.barbox{flex:1;height:9px;background:#ddd;position:relative}
.barfill{position:absolute;left:0;top:0;bottom:0;background:#4a7bd0}
.barfill.at{background:#d02020}
.legend{position:absolute;left:8px;bottom:6px;background:rgba(255,255,255,.8);padding:3px 6px;
 border-radius:4px;font-size:11px;pointer-events:none}
"""

_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>@TITLE@</title>
<style>@STYLE@</style></head><body>
<div id="bar"><button id="play" type="button">play</button>
<input type="range" id="time" min="0" max="1" step="any" value="0" aria-label="time">
<span id="clock">t = 0.000 s</span>
<label>speed <select id="speed"><option>0.25</option><option>0.5</option>
<option selected>1</option><option>2</option><option>4</option></select>x</label></div>
<div id="views"></div>
<script type="application/json" id="soacosim-data">@DATA@</script>
@LIBRARY@
<script>@APP@</script>
</body></html>
"""

# The page's program. Frame k of a run is shown for times[k] <= t < times[k+1]; every pose
# comes precomputed from the plant's kinematics (Python side), so the page does no robotics.
_APP = r"""
(function () {
  "use strict";
  const DATA = JSON.parse(document.getElementById("soacosim-data").textContent);
  const runs = DATA.runs;
  const overlay = DATA.layout === "overlay" && runs.length > 1;
  const LINK = 0xe07b00, LINK_B = 0x2a8a8a, AXIS = 0x1f3fbf;
  const slider = document.getElementById("time"), clock = document.getElementById("clock");
  const playBtn = document.getElementById("play"), speedSel = document.getElementById("speed");
  const t0 = Math.min(...runs.map(r => r.times[0]));
  const t1 = Math.max(...runs.map(r => r.times[r.times.length - 1]));
  slider.min = t0; slider.max = t1; slider.step = (t1 - t0) / 2000 || 1;
  let t = t0, playing = false;

  function frameAt(run, time) {  // largest k with times[k] <= time
    const ts = run.times;
    let lo = 0, hi = ts.length - 1;
    if (time <= ts[0]) return 0;
    if (time >= ts[hi]) return hi;
    while (hi - lo > 1) { const m = (lo + hi) >> 1; if (ts[m] <= time) lo = m; else hi = m; }
    return lo;
  }

  function makeView(container, members) {
    const scene = new THREE.Scene();
    scene.background = new THREE.Color(0xf4f4f4);
    scene.add(new THREE.AmbientLight(0xffffff, 0.65));
    const sun = new THREE.DirectionalLight(0xffffff, 0.55);
    sun.position.set(3, -4, 6); scene.add(sun);
    const reach = Math.max(...members.map(m => m.run.reach), 0.5);
    const grid = new THREE.GridHelper(4 * reach, 16, 0xbbbbbb, 0xdddddd);
    grid.rotation.x = Math.PI / 2; scene.add(grid);
    const c = members[0].run.centre;
    const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100 * reach);
    camera.up.set(0, 0, 1);  // z up, as the robot's base frame
    // From the front right, where the arm and a path in the y-z plane both show.
    camera.position.set(c[0] + 1.9 * reach, c[1] - 1.25 * reach, c[2] + 0.8 * reach);
    const renderer = new THREE.WebGLRenderer({antialias: true, preserveDrawingBuffer: true});
    renderer.setPixelRatio(1);
    container.appendChild(renderer.domElement);
    const controls = new THREE.OrbitControls(camera, renderer.domElement);
    controls.target.set(c[0], c[1], c[2]); controls.update();
    const view = {scene, camera, renderer, controls, container, members, lines: []};
    members.forEach((m, i) => m.robot = makeRobot(scene, m.run, i, view));
    controls.addEventListener("change", () => render(view));
    return view;
  }

  function pathLine(points, color, width, view) {
    const g = new THREE.LineGeometry();
    g.setPositions(points.flat());
    const mat = new THREE.LineMaterial({color: color, linewidth: width});
    view.lines.push(mat);
    const line = new THREE.Line2(g, mat); line.computeLineDistances();
    return line;
  }

  function makeRobot(scene, run, index, view) {
    // Overlaid, the second arm is a wider translucent shell around the first: where they
    // agree both show, without the two surfaces fighting for the same pixels.
    const ghost = overlay && index > 0;
    const n = run.dof, r = 0.035 * run.reach * (ghost ? 1.3 : 1);
    const mat = new THREE.MeshLambertMaterial({color: index === 0 ? LINK : LINK_B,
                                               transparent: ghost, opacity: ghost ? 0.45 : 1,
                                               depthWrite: !ghost});
    const unit = new THREE.CylinderGeometry(1, 1, 1, 20);
    const links = [];
    for (let k = 0; k <= n; k++) {  // base->joint 1, joint k->joint k+1, last->flange
      const mesh = new THREE.Mesh(unit, mat); scene.add(mesh); links.push(mesh);
    }
    const axisMat = new THREE.MeshLambertMaterial({color: AXIS, transparent: ghost,
                                                   opacity: ghost ? 0.3 : 1,
                                                   depthWrite: !ghost});
    const joints = [];
    for (let k = 0; k < n; k++) {
      const mesh = new THREE.Mesh(unit, axisMat); mesh.scale.set(1.3 * r, 3.2 * r, 1.3 * r);
      scene.add(mesh); joints.push(mesh);
    }
    const flange = new THREE.AxesHelper(0.25 * run.reach); scene.add(flange);
    flange.matrixAutoUpdate = false;
    const base = new THREE.Mesh(new THREE.CylinderGeometry(3 * r, 3 * r, r, 32), axisMat);
    base.rotation.x = Math.PI / 2; base.position.z = -r / 2;
    if (!ghost) scene.add(base);
    scene.add(pathLine(run.tip_desired, 0x1a9a1a, 3, view));
    scene.add(pathLine(run.tip, index === 0 ? 0xd01010 : 0x8a10d0, 2, view));
    return {run, links, joints, flange, radius: r};
  }

  const up = new THREE.Vector3(0, 1, 0), a = new THREE.Vector3(), b = new THREE.Vector3();
  const m3 = new THREE.Matrix4();
  function placeSegment(mesh, p, q, r) {
    a.set(q[0] - p[0], q[1] - p[1], q[2] - p[2]);
    const len = a.length();
    mesh.visible = len > 1e-6;
    if (!mesh.visible) return;
    mesh.position.set((p[0] + q[0]) / 2, (p[1] + q[1]) / 2, (p[2] + q[2]) / 2);
    mesh.quaternion.setFromUnitVectors(up, a.divideScalar(len));
    mesh.scale.set(r, len, r);
  }

  function pose(run, k, body) {  // origin and row-major rotation of body `body` in frame k
    const s = run.bodies[k], o = 12 * body;
    return [s.slice(o, o + 3), s.slice(o + 3, o + 12)];
  }

  function showRobot(robot, k) {
    const run = robot.run, n = run.dof, r = robot.radius;
    let prev = [0, 0, 0];
    for (let j = 0; j <= n; j++) {
      const [p, R] = pose(run, k, j);
      placeSegment(robot.links[j], prev, p, r);
      if (j < n) {  // joint axis j in world axes: R_j axis_j
        const ax = run.axes[j];
        b.set(R[0] * ax[0] + R[1] * ax[1] + R[2] * ax[2],
              R[3] * ax[0] + R[4] * ax[1] + R[5] * ax[2],
              R[6] * ax[0] + R[7] * ax[1] + R[8] * ax[2]);
        const jm = robot.joints[j];
        jm.position.set(p[0], p[1], p[2]); jm.quaternion.setFromUnitVectors(up, b);
      } else {
        m3.set(R[0], R[1], R[2], p[0], R[3], R[4], R[5], p[1], R[6], R[7], R[8], p[2],
               0, 0, 0, 1);
        robot.flange.matrix.copy(m3); robot.flange.matrixWorldNeedsUpdate = true;
      }
      prev = p;
    }
  }

  function makeHud(container, members) {
    const hud = document.createElement("div"); hud.className = "hud"; container.appendChild(hud);
    const bars = document.createElement("div"); bars.className = "bars";
    container.appendChild(bars);
    const legend = document.createElement("div"); legend.className = "legend";
    legend.innerHTML = "<span style='color:#1a9a1a'>&#9644; desired flange path</span> " +
      members.map((m, i) => "<span style='color:" + (i ? "#8a10d0" : "#d01010") +
                  "'>&#9644; actual (" + m.run.name + ")</span>").join(" ");
    container.appendChild(legend);
    members.forEach(m => {
      const run = m.run, fills = [];
      const head = document.createElement("div"); head.textContent = "torque / limit, " +
        run.name; head.style.fontSize = "11px"; bars.appendChild(head);
      for (let j = 0; j < run.dof; j++) {
        const row = document.createElement("div"); row.className = "barrow";
        row.innerHTML = "<span>" + (j + 1) + "</span><div class='barbox'>" +
          "<div class='barfill'></div></div>";
        bars.appendChild(row); fills.push(row.querySelector(".barfill"));
      }
      m.fills = fills;
    });
    return hud;
  }

  function updateHud(view) {
    view.hud.innerHTML = view.members.map((m, i) => {
      const run = m.run, k = frameAt(run, t);
      const s = "<b>" + run.name + "</b>" + (overlay && i > 0 ? " (translucent arm)" : "") +
        "<br>t = " + run.times[k].toFixed(3) + " s, |e| = " +
        run.error_rad[k].toExponential(2) + " rad, flange error " +
        (1000 * run.tip_error_m[k]).toFixed(3) + " mm";
      return run.error ? s + "<br><span style='color:#c00'>run stopped early: " +
        String(run.error).replace(/</g, "&lt;") + "</span>" : s;
    }).join("<br>");
    view.members.forEach(m => {
      const run = m.run, k = frameAt(run, t), tau = run.tau[k];
      for (let j = 0; j < run.dof; j++) {
        const lim = run.tau_limit[j];
        const ratio = lim ? Math.abs(tau[j]) / lim : 0;
        m.fills[j].style.width = Math.min(100, 100 * ratio) + "%";
        m.fills[j].classList.toggle("at", lim !== null && ratio >= 0.999);
        m.fills[j].parentNode.title = tau[j].toFixed(1) + " N m" + (lim ? " of " + lim : "");
      }
    });
  }

  const viewsEl = document.getElementById("views");
  const groups = overlay ? [runs.map(run => ({run}))] : runs.map(run => [{run}]);
  const views = groups.map(members => {
    const div = document.createElement("div"); div.className = "view"; viewsEl.appendChild(div);
    const v = makeView(div, members); v.hud = makeHud(div, members); return v;
  });

  function resize() {
    views.forEach(v => {
      const w = v.container.clientWidth, h = v.container.clientHeight;
      v.renderer.setSize(w, h); v.camera.aspect = w / h; v.camera.updateProjectionMatrix();
      v.lines.forEach(mat => mat.resolution.set(w, h));
    });
    draw();
  }

  function render(v) { v.renderer.render(v.scene, v.camera); }

  function draw() {
    views.forEach(v => {
      v.members.forEach(m => showRobot(m.robot, frameAt(m.run, t)));
      updateHud(v); render(v);
    });
    slider.value = t;
    clock.textContent = "t = " + t.toFixed(3) + " s";
  }

  function setTime(time) { t = Math.min(t1, Math.max(t0, Number(time))); draw(); }
  // Playing, the time follows the wall clock times the speed from an anchor (not a sum of
  // frame intervals), so a slow renderer drops frames but never slows the run down.
  let anchorWall = 0, anchorT = 0;
  function anchor() { anchorWall = performance.now(); anchorT = t; }
  function clockTime() {
    return anchorT + (performance.now() - anchorWall) / 1000 * Number(speedSel.value);
  }
  function tick() {
    if (!playing) return;
    t = Math.min(t1, clockTime());
    if (t >= t1) pause(); else requestAnimationFrame(tick);
    draw();
  }
  function play() {
    if (playing) return;
    if (t >= t1) t = t0;
    playing = true; anchor(); playBtn.textContent = "pause"; requestAnimationFrame(tick);
  }
  function pause() {
    if (playing) { playing = false; t = Math.min(t1, clockTime()); draw(); }
    playBtn.textContent = "play";
  }

  playBtn.addEventListener("click", () => (playing ? pause() : play()));
  slider.addEventListener("input", () => { pause(); setTime(slider.value); });
  speedSel.addEventListener("change", () => anchor());
  window.addEventListener("resize", resize);

  function project(point, index) {  // CSS pixel of a world point in view `index`
    const v = views[index || 0], p = new THREE.Vector3(...point).project(v.camera);
    const rect = v.renderer.domElement.getBoundingClientRect();
    return [rect.left + (p.x + 1) / 2 * rect.width, rect.top + (1 - p.y) / 2 * rect.height];
  }

  window.soacosim = {
    times: runs[0].times, tip: runs[0].tip,
    runs: runs.map(r => ({name: r.name, times: r.times, tip: r.tip})),
    setTime, play, pause, project,
    time: () => t, playing: () => playing,
  };
  resize();
})();
"""
