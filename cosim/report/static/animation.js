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
    // URDF colours are often white or light grey: less ambient light, and a fill light from
    // the other side, keep their shading (the line drawing's orange keeps its own lights).
    const meshed = members.some(m => (m.run.lines || []).some(x => !x));
    scene.add(new THREE.AmbientLight(0xffffff, meshed ? 0.38 : 0.65));
    const sun = new THREE.DirectionalLight(0xffffff, meshed ? 0.5 : 0.55);
    sun.position.set(3, -4, 6); scene.add(sun);
    if (meshed) {
      const fill = new THREE.DirectionalLight(0xffffff, 0.25);
      fill.position.set(-4, 3, 1); scene.add(fill);
    }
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

  // The page's mesh table, decoded once and shared by every run and view.
  function decode(text, Type) {
    const s = atob(text), bytes = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) bytes[i] = s.charCodeAt(i);
    return new Type(bytes.buffer);
  }
  const GEOMETRIES = (DATA.meshes || []).map(m => {
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(decode(m.p, Float32Array), 3));
    g.setIndex(new THREE.BufferAttribute(decode(m.i, Uint32Array), 1));
    g.computeVertexNormals(); g.computeBoundingSphere();
    return g;
  });
  const DEFAULT_RGBA = [0.72, 0.72, 0.74, 1];
  const materials = {};
  function surface(rgba, ghost) {  // one material per colour (flat: decimated meshes)
    const c = ghost ? [0.16, 0.54, 0.54, 0.45] : rgba, key = c.join() + (ghost ? "g" : "");
    if (!materials[key]) {
      materials[key] = new THREE.MeshPhongMaterial({
        color: new THREE.Color(c[0], c[1], c[2]), flatShading: true, shininess: 12,
        side: THREE.DoubleSide, transparent: c[3] < 1, opacity: c[3], depthWrite: c[3] >= 1});
    }
    return materials[key];
  }
  function primitive(v) {  // URDF box, cylinder (along z) and sphere
    if (v.kind === "box") return new THREE.BoxGeometry(v.size[0], v.size[1], v.size[2]);
    if (v.kind === "sphere") return new THREE.SphereGeometry(v.size[0], 24, 16);
    const g = new THREE.CylinderGeometry(v.size[0], v.size[0], v.size[1], 24);
    g.rotateX(Math.PI / 2);  // three.js cylinders stand along y
    return g;
  }
  let meshCount = 0;
  function placed(T) {  // origin + row-major rotation -> Matrix4
    return new THREE.Matrix4().set(T[3], T[4], T[5], T[0], T[6], T[7], T[8], T[1],
                                   T[9], T[10], T[11], T[2], 0, 0, 0, 1);
  }
  function makeVisuals(scene, run, ghost, parts) {
    // One group per body (index 0: the base, fixed), placed every frame; the visuals sit in
    // it at their fixed transform in that body's frame.
    const groups = [];
    for (let k = 0; k <= run.dof; k++) {
      const g = new THREE.Group(); g.matrixAutoUpdate = false; scene.add(g); groups.push(g);
      parts.push(g);
    }
    (run.visuals || []).forEach(v => {
      const holder = new THREE.Group(); holder.matrixAutoUpdate = false;
      holder.matrix.copy(placed(v.T)); groups[v.body + 1].add(holder);
      const own = v.rgba || null;
      if (v.kind === "mesh") {
        v.parts.forEach(id => {
          const rgba = own || DATA.meshes[id].color || DEFAULT_RGBA;
          holder.add(new THREE.Mesh(GEOMETRIES[id], surface(rgba, ghost)));
        });
      } else {
        holder.add(new THREE.Mesh(primitive(v), surface(own || DEFAULT_RGBA, ghost)));
      }
      meshCount++;
    });
    return groups;
  }

  function makeRobot(scene, run, index, view) {
    // Overlaid, the second arm is a wider translucent shell around the first: where they
    // agree both show, without the two surfaces fighting for the same pixels.
    const ghost = overlay && index > 0;
    const n = run.dof, r = 0.035 * run.reach * (ghost ? 1.3 : 1);
    const lines = run.lines || Array(n + 1).fill(true);
    const meshed = lines.some(x => !x);  // drawn from URDF visuals: thin joint axes
    const parts = [];  // everything of this arm (showRobots); the paths are not
    const mat = new THREE.MeshLambertMaterial({color: index === 0 ? LINK : LINK_B,
                                               transparent: ghost, opacity: ghost ? 0.45 : 1,
                                               depthWrite: !ghost});
    const unit = new THREE.CylinderGeometry(1, 1, 1, 20);
    const links = [];
    for (let k = 0; k <= n; k++) {  // base->joint 1, joint k->joint k+1, last->flange
      const mesh = new THREE.Mesh(unit, mat); scene.add(mesh); links.push(mesh);
      mesh.userData.shown = lines[k]; parts.push(mesh);
    }
    const axisMat = new THREE.MeshLambertMaterial({color: AXIS, transparent: ghost,
                                                   opacity: ghost ? 0.3 : 1,
                                                   depthWrite: !ghost});
    const joints = [];
    const axisR = meshed ? 0.3 * r : 1.3 * r, axisL = meshed ? 5 * r : 3.2 * r;
    for (let k = 0; k < n; k++) {
      const mesh = new THREE.Mesh(unit, axisMat); mesh.scale.set(axisR, axisL, axisR);
      scene.add(mesh); joints.push(mesh); parts.push(mesh);
    }
    const flange = new THREE.AxesHelper(0.25 * run.reach); scene.add(flange);
    flange.matrixAutoUpdate = false; parts.push(flange);
    const base = new THREE.Mesh(new THREE.CylinderGeometry(3 * r, 3 * r, r, 32), axisMat);
    base.rotation.x = Math.PI / 2; base.position.z = -r / 2;
    if (!ghost && lines[0]) { scene.add(base); parts.push(base); }
    const groups = makeVisuals(scene, run, ghost, parts);
    scene.add(pathLine(run.tip_desired, 0x1a9a1a, 3, view));
    scene.add(pathLine(run.tip, index === 0 ? 0xd01010 : 0x8a10d0, 2, view));
    return {run, links, joints, flange, groups, parts, radius: r};
  }

  let robotsShown = true;
  const up = new THREE.Vector3(0, 1, 0), a = new THREE.Vector3(), b = new THREE.Vector3();
  const m3 = new THREE.Matrix4();
  function placeSegment(mesh, p, q, r) {
    a.set(q[0] - p[0], q[1] - p[1], q[2] - p[2]);
    const len = a.length();
    mesh.visible = len > 1e-6 && mesh.userData.shown && robotsShown;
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
      }
      m3.set(R[0], R[1], R[2], p[0], R[3], R[4], R[5], p[1], R[6], R[7], R[8], p[2],
             0, 0, 0, 1);
      if (j < n) {
        const g = robot.groups[j + 1];
        g.matrix.copy(m3); g.matrixWorldNeedsUpdate = true;
      } else {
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

  function showRobots(on) {  // the arms (not the paths) on or off, e.g. to see the paths
    robotsShown = !!on;
    views.forEach(v => v.members.forEach(m => m.robot.parts.forEach(o => {
      o.visible = robotsShown;
    })));
    draw();  // placeSegment keeps hidden what the line drawing does not show
  }

  window.soacosim = {
    times: runs[0].times, tip: runs[0].tip,
    runs: runs.map(r => ({name: r.name, times: r.times, tip: r.tip})),
    setTime, play, pause, project, showRobots, meshes: meshCount,
    time: () => t, playing: () => playing,
  };
  resize();
})();
