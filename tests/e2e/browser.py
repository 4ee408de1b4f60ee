"""Headless Chromium for the browser tests (the MLflow UI, the API's /docs page), driven by playwright.

Needs Chromium (Debian's `chromium` package: `apt-get install chromium`; `scripts/test.sh` installs it
where it can, through scripts/install-browser.sh) and the `playwright` package (a dev dependency); a
module that sets `pytestmark = browser.REQUIRED` is skipped, saying which is missing, without them.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator

import pytest

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
PAGE_TIMEOUT_MS = 60_000  # a cold page on a loaded machine takes seconds

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - the dev extra installs it
    sync_playwright = None


def chromium_path() -> str | None:
    """HJEPA_CHROMIUM, else the first Chromium or Chrome on PATH."""
    return os.environ.get("HJEPA_CHROMIUM") or next(filter(None, map(shutil.which, CHROMIUM_NAMES)), None)


REQUIRED = [
    pytest.mark.skipif(sync_playwright is None, reason="playwright is not installed (pip install -e '.[dev]')"),
    pytest.mark.skipif(chromium_path() is None,
                       reason="no Chromium on this machine (Debian: apt-get install chromium; or set HJEPA_CHROMIUM)"),
]


@pytest.fixture(scope="module")
def page() -> Iterator:
    """One page of a headless Chromium, 1600x900, for the module."""
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium_path(), args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 900})
            page.set_default_timeout(PAGE_TIMEOUT_MS)
            yield page
        finally:
            browser.close()
