"""A URDF robot's meshes in the animation, in a real browser (issue 15): headless Chromium
(the setup of tests/test_browser.py: network off, WebGL through SwiftShader) opens the pages
of 20 s runs of example-robot-data's UR5 and Panda. The meshes are drawn where the plant's
kinematics puts them and move with the slider and play; a body whose mesh is missing falls
back to the line drawing; boxes, cylinders and spheres show as primitives; two runs side by
side and overlaid; the study report's per-run page; page sizes. Screenshots go to
results/test-artifacts/browser/ (meshes_*.png)."""

from __future__ import annotations

import importlib.util
import io
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from browser_helpers import ARTIFACTS, console_errors, open_page, requests_made
from PIL import Image
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select

from cosim.cli import main
from cosim.report.animate import load_run
from cosim.report_html import write_report_html
from cosim.results.outputs import refresh_manifest
from plant import Robot

_spec = importlib.util.spec_from_file_location(
    "robot_corpus", Path(__file__).parent / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

UR5 = corpus.ROBOTS / corpus.CORPUS["ur5"][0]
PANDA = corpus.ROBOTS / corpus.CORPUS["panda"][0]


def _scenario(folder: Path, name: str, plant: str, offset: list[float], duration: float,
              amplitude: float = 0.5) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f"""name = "{name}"
[plant]
{plant}
[trajectory]
type = "sines"
preset = "none"
amplitude = {amplitude}
frequency_hz = 0.25
offset = {offset}
[limits]
torque = false
[master]
duration = {duration}
""")
    return path


def _run(folder: Path, scenario: Path) -> Path:
    out = folder / scenario.stem
    assert main(["run", str(scenario), "--out", str(out), "--quiet", "--animate"]) == 0
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """20 s runs (CTC on sines) of the UR5 and the Panda, each with its animation.html."""
    tmp = tmp_path_factory.mktemp("mesh_runs")
    ur5 = _scenario(tmp, "ur5", f'urdf = "{UR5}"', [0.0, -1.2, 1.2, -1.0, -1.5, 0.0], 20.0)
    panda = _scenario(tmp, "panda", f'urdf = "{PANDA}"\ntip = "panda_hand_tcp"\n'
                                    "lock = { panda_finger_joint1 = 0.03 }",
                      [0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.0], 20.0)
    return {"ur5": _run(tmp, ur5), "panda": _run(tmp, panda), "tmp": tmp}


@pytest.fixture(scope="module")
def artifacts(request):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    yield ARTIFACTS
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    with capture.global_and_fixture_disabled():  # shown even when output is captured
        print(f"\nbrowser screenshots: {ARTIFACTS.resolve()}/meshes_*.png")


def _screenshot(driver, name: str | None, artifacts: Path | None) -> np.ndarray:
    png = driver.get_screenshot_as_png()
    if name is not None:
        (artifacts / f"meshes_{name}.png").write_bytes(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _arm_mask(driver, name: str, artifacts: Path) -> tuple[np.ndarray, np.ndarray]:
    """(screenshot, pixels where an arm is drawn): the page with its arms against the same
    page with them hidden (`showRobots(false)`: grid, paths and panels stay)."""
    driver.execute_script("window.soacosim.showRobots(false)")
    empty = _screenshot(driver, None, None)
    driver.execute_script("window.soacosim.showRobots(true)")
    img = _screenshot(driver, name, artifacts)
    return img, np.abs(img - empty).max(axis=-1) > 12


def _is_link(rgb: np.ndarray) -> np.ndarray:
    """The line drawing's orange (#e07b00), as tests/test_browser.py finds it."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r > 100) & (g > 0.35 * r) & (g < 0.75 * r) & (b < 0.25 * r)


def _pixel(driver, point: np.ndarray, view: int = 0) -> tuple[int, int]:
    x, y = driver.execute_script("return window.soacosim.project(arguments[0], arguments[1])",
                                 [float(v) for v in point], view)
    return int(round(x)), int(round(y))


def _at(driver, mask: np.ndarray, point: np.ndarray, half: int = 2, view: int = 0) -> bool:
    x, y = _pixel(driver, point, view)
    assert 0 <= x < mask.shape[1] and 0 <= y < mask.shape[0], (point, x, y)  # in the view
    return bool(mask[max(y - half, 0): y + half + 1, max(x - half, 0): x + half + 1].any())


def _centroids(robot: Robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """Where each mesh must show: its centroid (the file read by trimesh, independently of
    the page's decimated copy) placed by the plant's kinematics."""
    out = {}
    for v in robot.visuals:
        if v.path is None:
            continue
        c = trimesh.load(v.path, force="mesh").centroid * np.asarray(v.size)
        out[v.link] = (robot.visual_pose(q, v) @ np.append(c, 1.0))[:3]
    return out


def _q_at(res, t: float) -> np.ndarray:
    k = int(np.searchsorted(res.time, t))
    assert res.time[k] == t  # every frame is a logged sample
    return res["plant.q"][k]


def test_meshes_drawn_where_the_plant_puts_them_and_they_move(runs, browser, artifacts):
    page = runs["ur5"] / "animation.html"
    res = load_run(runs["ur5"])
    ur5 = corpus.load("ur5")
    open_page(browser, page)
    assert requests_made(browser) == [page.resolve().as_uri()]  # self-contained
    times = browser.execute_script("return window.soacosim.times")
    assert len(times) == 501 and browser.execute_script("return window.soacosim.meshes") == 7
    img0, mask0 = _arm_mask(browser, "ur5_t0", artifacts)
    assert mask0.sum() > 3000  # the arm covers a good part of the view
    q0 = _q_at(res, times[0])
    fk = ur5.forward_kinematics(q0)
    for k in (1, 2):  # upper arm and forearm: their meshes, not the orange line drawing
        assert not _at(browser, _is_link(img0), 0.5 * (fk[k, :3, 3] + fk[k + 1, :3, 3]))
    for link, p in _centroids(ur5, q0).items():
        assert _at(browser, mask0, p), link
    # 1 m above the base, where the arm is not at t = 0: nothing drawn (the check can fail).
    assert not _at(browser, mask0, np.array([0.0, 0.0, 1.0]))

    k = len(times) // 4  # t = 5 s: a quarter period of the 0.25 Hz sines
    browser.execute_script("window.soacosim.setTime(arguments[0])", times[k])
    _, mask1 = _arm_mask(browser, "ur5_t5", artifacts)
    for link, p in _centroids(ur5, _q_at(res, times[k])).items():
        assert _at(browser, mask1, p), link
    assert (mask0 != mask1).sum() > 1000
    assert f"t = {times[k]:.3f} s" in browser.find_element(By.ID, "clock").text

    browser.execute_script("window.soacosim.setTime(0)")
    Select(browser.find_element(By.ID, "speed")).select_by_visible_text("4")
    browser.find_element(By.ID, "play").click()
    time.sleep(1.0)
    browser.find_element(By.ID, "play").click()
    assert browser.execute_script("return window.soacosim.time()") > 2.0
    _, mask2 = _arm_mask(browser, "ur5_after_play", artifacts)
    assert (mask0 != mask2).sum() > 300
    assert console_errors(browser) == []


def test_a_body_whose_mesh_is_missing_is_drawn_as_lines(runs, browser, artifacts, capsys):
    src = corpus.ROBOTS / "ur_description"
    dst = runs["tmp"] / "copy" / "example-robot-data" / "robots" / "ur_description"
    shutil.copytree(src / "urdf", dst / "urdf")
    shutil.copytree(src / "meshes" / "ur5" / "visual", dst / "meshes" / "ur5" / "visual")
    urdf = dst / "urdf" / "ur5_robot.urdf"
    sc = _scenario(runs["tmp"], "ur5_gap", f'urdf = "{urdf}"',
                   [0.0, -1.2, 1.2, -1.0, -1.5, 0.0], 0.5)
    run = _run(runs["tmp"], sc)
    (dst / "meshes" / "ur5" / "visual" / "forearm.dae").unlink()
    capsys.readouterr()
    assert main(["animate", str(run), "--out", str(run / "gap.html")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "forearm.dae' not found" in err[0] and "'forearm_link'" in err[0]
    open_page(browser, run / "gap.html")
    assert browser.execute_script("return window.soacosim.meshes") == 6
    img, mask = _arm_mask(browser, "ur5_missing_forearm", artifacts)
    robot = Robot.from_urdf(urdf)
    q = load_run(run)["plant.q"][0]
    fk = robot.forward_kinematics(q)
    # The forearm (body 2) is its line: an orange cylinder from joint 3 to joint 4.
    mid = 0.5 * (fk[2, :3, 3] + fk[3, :3, 3])
    assert _at(browser, _is_link(img), mid)
    assert _is_link(img).sum() > 300
    others = _centroids(robot, q)
    for link in ("upper_arm_link", "wrist_1_link"):  # the rest still meshes
        assert _at(browser, mask, others[link]), link
    assert console_errors(browser) == []


ARM = """<?xml version="1.0"?>
<robot name="blocks">
  <material name="green"><color rgba="0.1 0.7 0.2 1"/></material>
  <link name="base"><visual><origin xyz="0 0 -0.05"/><geometry><box size="0.5 0.5 0.1"/>
    </geometry><material name="green"/></visual></link>
  <link name="upper">{inertial}<visual><origin xyz="0 0 0.4"/>
    <geometry><cylinder radius="0.06" length="0.8"/></geometry>
    <material name="blue"><color rgba="0.1 0.2 0.9 1"/></material></visual></link>
  <link name="lower">{inertial}<visual><origin xyz="0.35 0 0" rpy="0 1.5707963267948966 0"/>
    <geometry><cylinder radius="0.05" length="0.7"/></geometry><material name="blue"/>
    </visual></link>
  <link name="ball"><visual><geometry><sphere radius="0.09"/></geometry>
    <material name="red"><color rgba="0.9 0.1 0.1 1"/></material></visual></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="100" velocity="3"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="lower"/>
    <origin xyz="0 0 0.8"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="100" velocity="3"/></joint>
  <joint name="tip" type="fixed"><parent link="lower"/><child link="ball"/>
    <origin xyz="0.7 0 0"/></joint>
</robot>
"""


def test_boxes_cylinders_spheres_are_primitives_in_their_colours(runs, browser, artifacts):
    inertial = ('<inertial><mass value="2"/><inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" '
                'iyz="0" izz="0.01"/></inertial>')
    urdf = runs["tmp"] / "blocks.urdf"
    urdf.write_text(ARM.format(inertial=inertial))
    sc = _scenario(runs["tmp"], "blocks", f'urdf = "{urdf}"\ntip = "ball"', [0.3, -0.6], 1.0)
    run = _run(runs["tmp"], sc)
    open_page(browser, run / "animation.html")
    assert browser.execute_script("return window.soacosim.meshes") == 4
    img = _screenshot(browser, "primitives", artifacts)
    robot = Robot.from_urdf(urdf, tip="ball")
    q = load_run(run)["plant.q"][0]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > 1.5 * r) & (b > 1.5 * g) & (b > 60)
    red = (r > 1.8 * g) & (r > 1.8 * b) & (r > 60)
    green = (g > 1.5 * r) & (g > 1.5 * b) & (g > 60)
    upper, lower, ball = (robot.visual_pose(q, v)[:3, 3] for v in robot.visuals[1:])
    assert _at(browser, blue, upper) and _at(browser, blue, lower)  # the cylinders' centres
    assert _at(browser, red, ball)
    assert _at(browser, green, np.array([0.2, -0.2, -0.05]))  # a corner of the base box
    assert not _at(browser, blue, np.array([0.0, 0.0, 1.3]))  # above the arm: not drawn
    for p in (0.5 * (upper + lower), lower):  # no line drawing: every body has visuals
        assert not _at(browser, _is_link(img), p)
    assert console_errors(browser) == []


def test_two_mesh_robots_side_by_side_and_overlaid(runs, browser, artifacts):
    pair = runs["tmp"] / "pair.html"
    assert main(["animate", str(runs["ur5"]), str(runs["panda"]), "--out", str(pair)]) == 0
    open_page(browser, pair)
    assert browser.execute_script("return window.soacosim.runs.map(r => r.name)") == [
        "ur5", "panda"]
    assert len(browser.find_elements(By.CSS_SELECTOR, "#views canvas")) == 2
    assert browser.execute_script("return window.soacosim.meshes") == 7 + 11
    browser.execute_script("window.soacosim.setTime(3.0)")
    _, mask = _arm_mask(browser, "pair", artifacts)
    half = mask.shape[1] // 2
    assert mask[:, :half].sum() > 2000 and mask[:, half:].sum() > 2000
    for view, (name, run) in enumerate((("ur5", runs["ur5"]), ("panda", runs["panda"]))):
        robot = corpus.load(name) if name == "ur5" else Robot.from_urdf(
            PANDA, tip="panda_hand_tcp", lock={"panda_finger_joint1": 0.03})
        q = _q_at(load_run(run), 3.0)
        for link, p in _centroids(robot, q).items():
            if link not in ("panda_leftfinger", "panda_rightfinger"):  # a few pixels wide
                assert _at(browser, mask, p, view=view), (name, link)
    assert console_errors(browser) == []

    overlay = runs["tmp"] / "overlay.html"
    assert main(["animate", str(runs["panda"]), str(runs["panda"]), "--overlay",
                 "--out", str(overlay)]) == 0
    open_page(browser, overlay)
    assert len(browser.find_elements(By.CSS_SELECTOR, "#views canvas")) == 1
    assert browser.execute_script("return window.soacosim.meshes") == 22
    _, mask = _arm_mask(browser, "overlay", artifacts)
    assert mask.sum() > 3000
    assert console_errors(browser) == []


def test_report_run_page_has_the_meshes(runs, browser, artifacts):
    study = runs["tmp"] / "study"
    shutil.copytree(runs["ur5"], study / "ur5")
    (study / "ur5" / "animation.html").unlink()
    refresh_manifest(study / "ur5")  # the folder without its page still verifies
    rec = json.loads((study / "ur5" / "summary.json").read_text()) | {"scenario": "ur5"}
    write_report_html(study, [rec], {"a check": True})
    page = study / "ur5" / "animation.html"
    assert "<script src=\"../three.min.js\">" in page.read_text()
    open_page(browser, page)
    assert browser.execute_script("return window.soacosim.meshes") == 7
    base = study.resolve().as_uri() + "/"
    assert sorted(u[len(base):] for u in requests_made(browser)) == ["three.min.js",
                                                                "ur5/animation.html"]
    _, mask = _arm_mask(browser, "report_run", artifacts)
    assert mask.sum() > 3000
    assert console_errors(browser) == []


def test_a_20_s_mesh_run_page_stays_within_5_mb(runs):
    for name in ("ur5", "panda"):  # the Panda's 11 MB of COLLADA: the heavier
        page = runs[name] / "animation.html"
        assert "<script src" not in page.read_text()  # the library inlined
        assert page.stat().st_size <= 5e6, (name, page.stat().st_size)
