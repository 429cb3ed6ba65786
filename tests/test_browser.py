"""The animation and the study report in a real browser: headless Chromium (Debian's
chromium + chromium-driver, installed by .ci/run) driven by Selenium, the network switched
off, WebGL through SwiftShader. Screenshots are kept under results/test-artifacts/browser/
(printed at the end of the module)."""

from __future__ import annotations

import io
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
from browser_helpers import ARTIFACTS, console_errors, open_page, requests_made
from PIL import Image
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.ui import Select

from cosim.cli import main
from cosim.report.animate import load_run
from cosim.report_html import write_report_html
from cosim.study import run_study
from plant import Robot

CASES = ["joint_ctc_x1.5", "joint_actc_x1.5"]


@pytest.fixture(scope="module")
def artifacts(request):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    yield ARTIFACTS
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    with capture.global_and_fixture_disabled():  # shown even when output is captured
        print(f"\nbrowser screenshots: {ARTIFACTS.resolve()}/")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """Two 20 s thesis runs (CTC, ACTC at x1.5) as a study, with its report.html, the
    CTC | ACTC page, and a self-contained animation of the CTC run."""
    out = tmp_path_factory.mktemp("study")
    res = run_study(out, jobs=2, cases=CASES, echo=lambda *_: None)
    assert main(["animate", str(out / CASES[0]), "--out", str(out / "alone.html")]) == 0
    assert main(["animate", str(out / CASES[0]), str(out / CASES[1]),
                 "--out", str(out / "pair.html")]) == 0
    return out, res


def _screenshot(driver, name: str, artifacts: Path) -> np.ndarray:
    png = driver.get_screenshot_as_png()
    (artifacts / f"{name}.png").write_bytes(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _is_link(rgb: np.ndarray) -> np.ndarray:
    """The links' orange (#e07b00) under any of the page's lighting: red dominant, green
    about half of it, little blue — unlike the background, grid, blue joint axes and the
    red/green paths."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r > 100) & (g > 0.35 * r) & (g < 0.75 * r) & (b < 0.25 * r)


def _link_midpoints(robot: Robot, q: np.ndarray, min_length: float = 0.3) -> list[np.ndarray]:
    """Midpoints of the long links (base, then joint k to k+1) from the plant's own
    kinematics: where the arm must be drawn."""
    origins = [np.zeros(3)] + [T[:3, 3] for T in robot.forward_kinematics(q)]
    return [(a + b) / 2 for a, b in zip(origins, origins[1:], strict=False)
            if np.linalg.norm(b - a) > min_length]


def _is_colour(rgb: np.ndarray) -> np.ndarray:
    """Anything but the grey background and grid."""
    return (rgb.max(axis=-1) - rgb.min(axis=-1)) > 40


def _drawn_at(driver, img: np.ndarray, point: np.ndarray, half: int = 2,
              drawn=_is_link) -> bool:
    x, y = driver.execute_script("return window.soacosim.project(arguments[0], 0)",
                                 [float(v) for v in point])
    x, y = int(round(x)), int(round(y))
    patch = img[max(y - half, 0): y + half + 1, max(x - half, 0): x + half + 1]
    return bool(drawn(patch).any())


def _q_at(res, t: float) -> np.ndarray:
    k = int(np.searchsorted(res.time, t))
    assert res.time[k] == t  # every frame is a logged sample
    return res["plant.q"][k]


def test_animation_draws_the_arm_where_the_plant_puts_it_and_it_moves(study, browser,
                                                                       artifacts):
    out, _ = study
    run = load_run(out / CASES[0])
    robot = Robot.irb6620()
    open_page(browser, out / "alone.html")
    times = browser.execute_script("return window.soacosim.times")
    assert times[0] == 0.0 and times[-1] == pytest.approx(20.0)
    # Self-contained: the page fetched nothing besides itself.
    assert requests_made(browser) == [(out / "alone.html").resolve().as_uri()]
    img0 = _screenshot(browser, "animation_t0", artifacts)
    assert _is_link(img0).sum() > 2000  # the arm covers a good part of the view
    mids0 = _link_midpoints(robot, _q_at(run, times[0]))
    assert len(mids0) >= 3
    assert all(_drawn_at(browser, img0, p) for p in mids0)
    # Far from the arm: no link drawn (the check can fail).
    assert not _drawn_at(browser, img0, np.array([0.0, 0.0, 3.5]))

    # Set the slider's time through the API: the arm is redrawn where q(t) puts it.
    k = len(times) // 8  # t = 2.5 s: joint 1 has turned by ~0.8 rad
    browser.execute_script("window.soacosim.setTime(arguments[0])", times[k])
    img1 = _screenshot(browser, "animation_t2.5", artifacts)
    mids1 = _link_midpoints(robot, _q_at(run, times[k]))
    assert all(_drawn_at(browser, img1, p) for p in mids1)
    moved = (_is_link(img0) != _is_link(img1)).sum()
    assert moved > 1000
    assert f"t = {times[k]:.3f} s" in browser.find_element(By.ID, "clock").text

    # The slider: End moves it to the last instant, and the shown time follows.
    slider = browser.find_element(By.ID, "time")
    slider.send_keys(Keys.END)
    assert browser.find_element(By.ID, "clock").text == f"t = {times[-1]:.3f} s"
    assert float(slider.get_attribute("value")) == pytest.approx(times[-1])
    slider.send_keys(Keys.HOME)
    assert browser.find_element(By.ID, "clock").text == "t = 0.000 s"

    # Play at 4x: time runs on its own (wall clock x speed) and the arm moves; pause stops.
    Select(browser.find_element(By.ID, "speed")).select_by_visible_text("4")
    browser.find_element(By.ID, "play").click()
    time.sleep(1.0)
    browser.find_element(By.ID, "play").click()
    t_paused = browser.execute_script("return window.soacosim.time()")
    assert t_paused > 2.0 and not browser.execute_script("return window.soacosim.playing()")
    img2 = _screenshot(browser, "animation_after_play", artifacts)
    assert (_is_link(img0) != _is_link(img2)).sum() > 100
    time.sleep(0.3)
    assert browser.execute_script("return window.soacosim.time()") == t_paused
    assert console_errors(browser) == []


def test_animation_flange_positions_are_the_plant_kinematics(study, browser):
    out, _ = study
    run = load_run(out / CASES[0])
    robot = Robot.irb6620()
    open_page(browser, out / "alone.html")
    times, tip = browser.execute_script(
        "return [window.soacosim.times, window.soacosim.tip]")
    assert len(tip) == len(times) and len(times) == 501  # 25 frames per simulated second
    for k in (0, 37, 250, 333, len(times) - 1):
        expect = robot.tip_pose(_q_at(run, times[k]))[:3, 3]
        assert np.max(np.abs(np.array(tip[k]) - expect)) <= 1e-9
    assert console_errors(browser) == []


def test_two_runs_side_by_side(study, browser, artifacts):
    out, _ = study
    open_page(browser, out / "pair.html")
    names = browser.execute_script("return window.soacosim.runs.map(r => r.name)")
    assert names == CASES
    assert len(browser.find_elements(By.CSS_SELECTOR, "#views canvas")) == 2
    img = _screenshot(browser, "pair", artifacts)
    half = img.shape[1] // 2
    assert _is_link(img[:, :half]).sum() > 1000 and _is_link(img[:, half:]).sum() > 1000
    assert console_errors(browser) == []

    # Overlaid, into the default file beside the first run: one scene, both arms.
    assert main(["animate", str(out / CASES[0]), str(out / CASES[1]), "--overlay"]) == 0
    open_page(browser, out / f"{CASES[0]}_vs_{CASES[1]}.html")
    assert browser.execute_script("return window.soacosim.runs.length") == 2
    assert len(browser.find_elements(By.CSS_SELECTOR, "#views canvas")) == 1
    browser.execute_script("window.soacosim.setTime(3.0)")
    img = _screenshot(browser, "overlay", artifacts)
    robot = Robot.irb6620()
    for case in CASES:  # each arm shows (the second as a shell around the first)
        q = _q_at(load_run(out / case), 3.0)
        assert all(_drawn_at(browser, img, p, drawn=_is_colour)
                   for p in _link_midpoints(robot, q))
    assert not _drawn_at(browser, img, np.array([0.0, 0.0, 3.5]), drawn=_is_colour)
    assert console_errors(browser) == []


def test_torque_bars_turn_red_at_the_limit(tmp_path, browser, artifacts):
    sc = tmp_path / "weak.toml"  # limits far below gravity's torques: the arm sags on them
    sc.write_text('name = "weak"\nstudy = "joint"\n[controller]\ntype = "ctc"\n'
                  '[limits]\ntorque = [300.0, 800.0, 400.0, 100.0, 100.0, 50.0]\n'
                  '[master]\nduration = 0.4\n')
    assert main(["run", str(sc), "--out", str(tmp_path / "w"), "--quiet", "--animate"]) == 0
    run = load_run(tmp_path / "w")
    limits = np.array([300.0, 800.0, 400.0, 100.0, 100.0, 50.0])
    open_page(browser, tmp_path / "w" / "animation.html")
    times = browser.execute_script("return window.soacosim.times")
    for t in (times[0], times[len(times) // 2], times[-1]):
        browser.execute_script("window.soacosim.setTime(arguments[0])", t)
        red = browser.execute_script(
            "return Array.from(document.querySelectorAll('.barfill'))"
            ".map(b => b.classList.contains('at'))")
        tau = run["limit.tau"][int(np.searchsorted(run.time, t))]
        assert red == (np.abs(tau) >= 0.999 * limits).tolist()
    assert any(red)  # by the end joint 2 at least sits on its limit
    _screenshot(browser, "torque_bars_at_limit", artifacts)
    assert console_errors(browser) == []


def _wait(driver, script: str, *args, timeout: float = 20.0) -> None:
    """Until `script` returns true (a page loading after a click, on a loaded machine)."""
    end = time.monotonic() + timeout
    while not driver.execute_script(script, *args):
        assert time.monotonic() < end, f"timed out waiting for: {script}"
        time.sleep(0.05)


def _column(driver, col: int) -> list[str]:
    return [td.get_attribute(f"data-{kind}") for td in driver.find_elements(
        By.CSS_SELECTOR, f"#summary tbody tr td:nth-child({col + 1})")
        for kind in ("num", "text") if td.get_attribute(f"data-{kind}") is not None]


def test_report_sorts_loads_runs_lazily_and_stays_inside_its_folder(study, browser,
                                                                     artifacts):
    out, res = study
    page = (out / "report.html").read_text()
    # Every link is relative and inside the study folder; one copy of three.js.
    for link in re.findall(r"(?:src|href)=['\"]([^'\"#]+)", page):
        assert "://" not in link and not link.startswith("/")
        assert (out / link).resolve().is_relative_to(out.resolve()), link
        assert (out / link).is_file(), link
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("three*.js")) == [
        "three.min.js"]
    assert "<script src" not in page  # the report itself inlines no library
    open_page(browser, out / "report.html")
    checks = browser.find_element(By.ID, "checks").text
    assert "PASS: joint x1.5: ACTC below CTC" in checks
    # Lazy: nothing of a run is loaded before it is opened.
    assert browser.execute_script(
        "return document.querySelectorAll('details.run [src]').length") == 0
    head = browser.find_elements(By.CSS_SELECTOR, "#summary th")
    rms = [h.text for h in head].index("RMS error [rad]")
    records = {r["scenario"]: r["rms_error_rad"] for r in res["records"]}
    head[rms].click()
    values = [float(v) for v in _column(browser, rms)]
    assert values == sorted(records.values())
    head[rms].click()
    assert [float(v) for v in _column(browser, rms)] == sorted(records.values(), reverse=True)
    head[0].click()
    assert _column(browser, 0) == sorted(records)

    run = browser.find_element(By.ID, f"run-{CASES[1]}")
    run.find_element(By.TAG_NAME, "summary").click()
    frame = run.find_element(By.TAG_NAME, "iframe")
    _wait(browser, "return !!arguments[0].getAttribute('src')", frame)  # after 'toggle'
    assert frame.get_attribute("src").endswith(f"{CASES[1]}/animation.html")
    browser.execute_script("arguments[0].scrollIntoView()", frame)
    browser.switch_to.frame(frame)
    _wait(browser, "return !!(window.soacosim && window.soacosim.times)")  # loads on open
    assert len(browser.execute_script("return window.soacosim.times")) == 501
    browser.switch_to.default_content()
    images = run.find_elements(By.TAG_NAME, "img")
    assert len(images) == 4
    for im in images:
        _wait(browser, "return arguments[0].complete", im)
        assert browser.execute_script("return arguments[0].naturalWidth", im) > 0
    fetched = requests_made(browser)
    # Fetched: the report, the summary figure, and only the opened run's files (its
    # animation with the one shared three.js, its figures), all inside the folder.
    base = out.resolve().as_uri() + "/"
    assert all(u.startswith(base) for u in fetched), fetched
    assert sorted(u[len(base):] for u in fetched) == sorted(
        ["report.html", "summary.png", "three.min.js", f"{CASES[1]}/animation.html"]
        + [f"{CASES[1]}/{f}" for f in ("tracking.png", "errors.png", "torques.png",
                                       "masses.png")])
    _screenshot(browser, "report_run_open", artifacts)
    assert console_errors(browser) == []


def test_report_and_animation_files(study):
    out, _ = study
    # A 20 s run's self-contained animation, library included, stays a few MB.
    assert (out / "alone.html").stat().st_size <= 5e6
    assert "<script src" not in (out / "alone.html").read_text()
    meta = json.loads((out / CASES[0] / "metadata.json").read_text())
    assert meta["scenario"]["master"]["duration"] == 20.0


def test_thesis_animate_pairs_ctc_with_actc(study, browser):
    out, res = study
    assert not (out / "compare").exists()  # only `thesis --animate` writes the pairs
    write_report_html(out, res["records"], res["checks"], comparisons=True)
    page = (out / "report.html").read_text()
    assert "href='compare/joint_x1.5.html'" in page
    open_page(browser, out / "compare" / "joint_x1.5.html")
    assert browser.execute_script("return window.soacosim.runs.map(r => r.name)") == CASES
    assert console_errors(browser) == []
