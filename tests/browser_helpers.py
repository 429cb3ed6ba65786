"""What the browser tests share (tests/test_browser.py, tests/test_browser_meshes.py): one
headless Debian Chromium (installed by .ci/run) driven by Selenium, the network switched off
(name lookups fail and the page is emulated offline), WebGL through SwiftShader, and the
DevTools logs the tests read. The `browser` fixture (tests/conftest.py) starts it once per
test session."""

from __future__ import annotations

import json
import os
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

ARTIFACTS = Path(os.environ.get("SOACOSIM_TEST_ARTIFACTS", "results/test-artifacts/browser"))
WIDTH, HEIGHT = 1100, 760


def start_browser(chromium: str = "/usr/bin/chromium",
                  chromedriver: str = "/usr/bin/chromedriver") -> webdriver.Chrome:
    """Chromium and its driver at the paths given (tests/conftest.py finds them, or skips
    the test naming the Debian packages)."""
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                f"--window-size={WIDTH},{HEIGHT}", "--force-device-scale-factor=1",
                "--host-resolver-rules=MAP * ~NOTFOUND", "--allow-file-access-from-files"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(chromedriver), options=opts)
    driver.execute_cdp_cmd("Network.enable", {})
    driver.execute_cdp_cmd("Network.emulateNetworkConditions", {
        "offline": True, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1})
    return driver


def open_page(driver, path: Path) -> None:
    driver.get_log("browser")  # drop the previous page's messages and requests
    driver.get_log("performance")
    driver.get(path.resolve().as_uri())


def requests_made(driver) -> list[str]:
    """Every URL the page asked for since it was opened (DevTools Network events)."""
    urls = []
    for entry in driver.get_log("performance"):
        msg = json.loads(entry["message"])["message"]
        if msg["method"] == "Network.requestWillBeSent":
            urls.append(msg["params"]["request"]["url"])
    return urls


def console_errors(driver) -> list[str]:
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
