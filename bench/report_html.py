"""Benchmark: how fast the thesis report.html opens in headless Chromium (the browser of
tests/test_browser.py), against one run's animation page opened in the same browser, and
how large the pages are.

    python bench/report_html.py [--study results/thesis] [--repeats 5] [--out FILE]

With no report.html in --study, runs the thesis study there first (`soacosim thesis`).
Prints a table and writes JSON. Targets (issue 15): the report opens in <= 3 s; a 20 s
run's self-contained animation, three.js included, is <= 5 MB.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

# This folder holds bench/cosim.py: keep it from shadowing the cosim package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from cosim.report.animate import write_animation  # noqa: E402


def browser() -> webdriver.Chrome:
    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                "--window-size=1100,760", "--host-resolver-rules=MAP * ~NOTFOUND"):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)


def open_times(driver: webdriver.Chrome, page: Path, repeats: int) -> list[float]:
    """Seconds from navigation start to the end of the load event (the page's scripts
    have run), each time from a blank page with the cache cleared."""
    out = []
    for _ in range(repeats):
        driver.get("about:blank")
        driver.execute_cdp_cmd("Network.clearBrowserCache", {})
        t0 = time.perf_counter()
        driver.get(page.resolve().as_uri())  # returns after the load event
        wall = time.perf_counter() - t0
        nav = driver.execute_script(
            "const t = performance.getEntriesByType('navigation')[0];"
            "return t ? t.loadEventEnd / 1000 : null")
        out.append(nav if nav else wall)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="results/thesis", help="study folder [results/thesis]")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") /
                                         "report_html.json"),
                    help="JSON output [bench/results/report_html.json]")
    args = ap.parse_args()
    study = Path(args.study)
    if not (study / "report.html").is_file():
        from cosim.cli import main as cli

        print(f"no {study}/report.html: running the thesis study there first")
        if cli(["thesis", "--out", str(study), "--jobs", "2"]) not in (0, 1):
            return 1
    anims = sorted(study.glob("*/animation.html"))
    if not anims:
        print(f"{study}: no run animations (was the study written with --no-plots?)",
              file=sys.stderr)
        return 1
    run = next((a for a in anims if a.parent.name == "ellipse_actc_x1.5"), anims[0])
    with tempfile.TemporaryDirectory() as tmp:
        alone = write_animation([run.parent], Path(tmp) / "alone.html")
        alone_mb = alone.stat().st_size / 1e6
    driver = browser()
    try:
        report = open_times(driver, study / "report.html", args.repeats)
        anim = open_times(driver, run, args.repeats)
    finally:
        driver.quit()
    res = {
        "study": str(study), "runs": len(anims), "repeats": args.repeats,
        "report_open_s_median": statistics.median(report),
        "animation_open_s_median": statistics.median(anim),
        "ratio_report_to_animation": statistics.median(report) / statistics.median(anim),
        "report_html_kb": (study / "report.html").stat().st_size / 1e3,
        "three_js_kb": (study / "three.min.js").stat().st_size / 1e3,
        "run_animation_kb_max": max(a.stat().st_size for a in anims) / 1e3,
        "self_contained_animation_mb": alone_mb,
        "folder_animations_mb": sum(a.stat().st_size for a in anims) / 1e6,
    }
    print(f"{'what':44s} {'value':>10s}")
    print(f"{'report.html opens (median), s':44s} {res['report_open_s_median']:10.3f}")
    print(f"{'one run animation opens (median), s':44s} {res['animation_open_s_median']:10.3f}")
    print(f"{'ratio report / animation':44s} {res['ratio_report_to_animation']:10.2f}")
    print(f"{'report.html, kB':44s} {res['report_html_kb']:10.1f}")
    print(f"{'three.min.js (one shared copy), kB':44s} {res['three_js_kb']:10.1f}")
    print(f"{'largest run animation.html, kB':44s} {res['run_animation_kb_max']:10.1f}")
    print(f"{'self-contained 20 s animation, MB':44s} {res['self_contained_animation_mb']:10.2f}")
    print(f"{'all run animations of the study, MB':44s} {res['folder_animations_mb']:10.2f}")
    ok = res["report_open_s_median"] <= 3.0 and alone_mb <= 5.0
    print(f"targets (report <= 3 s, animation <= 5 MB): {'met' if ok else 'MISSED'}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
