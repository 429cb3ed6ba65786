"""Session-wide fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def browser():
    """One headless Chromium for every browser test (tests/browser_helpers.py)."""
    from browser_helpers import start_browser  # selenium is imported only where needed

    driver = start_browser()
    yield driver
    driver.quit()
