"""The report page in headless Chromium, opened from the file `hjepa report` wrote.

`hjepa demo` runs a tiny pixel sweep on Push with a hierarchical and a random planner (real collect,
train and evaluate: its evaluations write rollout GIFs and the probe's figures, its MLflow runs the
code version). A Reach scaling sweep with synthetic results (tests/service/test_report.py) is stored
beside it in the demo's database and fitted through the API, so the page also has the fit's plots.
Then `hjepa report 1 2 --out DIR` writes the page, and Chromium opens DIR/report.html: it loads, every
image decodes (naturalWidth > 0), and nothing is logged to the console as an error.

Needs Chromium and playwright, as tests/e2e/test_mlflow_ui.py does (skipped, saying which is missing).
"""

from __future__ import annotations

import contextlib
import io
import re

import pytest
from fastapi.testclient import TestClient

from service.api.main import create_app
from service.cli import build_parser, main
from service.client import Client
from service.db import Database
from service.settings import Settings
from service.tables import User
from tests.e2e.specs import sweep_yaml
from tests.e2e.browser import chromium_path, sync_playwright
from tests.service.test_report import store_reach_scaling

pytestmark = [
    pytest.mark.skipif(sync_playwright is None, reason="playwright is not installed (pip install -e '.[dev]')"),
    pytest.mark.skipif(chromium_path() is None,
                       reason="no Chromium on this machine (Debian: apt-get install chromium; or set HJEPA_CHROMIUM)"),
]
PUSH = {"planner.kind": ["hierarchical", "random"]}
EVALUATION = {"episodes": 2, "media_episodes": 1, "diversity_goals": 0, "prediction_windows": 0,
              "probe": {"states": 2}}
PAGE_TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    """DIR after `hjepa report 1 2 --out DIR` over the demo's Push sweep (1) and the stored Reach sweep (2)."""
    root = tmp_path_factory.mktemp("report-page")
    sweep = root / "push.yaml"
    sweep.write_text(sweep_yaml("report-push", PUSH, task="push", evaluation=EVALUATION))
    data_dir = root / "data"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["demo", "--data-dir", str(data_dir), "--sweep", str(sweep), "--quiet"]) == 0
    settings = Settings(data_dir=data_dir)
    db = Database(settings.database_url)
    token = (data_dir / "demo-token").read_text().strip()
    with TestClient(create_app(settings, db=db)) as http:
        client = Client("http://test", token, http=http)
        with db.read() as session:
            user = session.get(User, client.me()["id"])
        reach = store_reach_scaling(db, user)
        assert reach.sweep_id == 2
        client.create_fit({"sweep_id": reach.sweep_id, "config": {"n_bootstrap": 50, "seed": 0}})
        out = root / "report"
        args = build_parser("report").parse_args(["report", "1", "2", "--out", str(out)])
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            assert args._run(args, client=client) == 0
    db.dispose()
    assert "MLflow: logged" in printed.getvalue(), printed.getvalue()
    return out


def test_the_report_page_loads_its_images_render_and_the_console_stays_clean(report_dir, tmp_path):
    page_file = report_dir / "report.html"
    html = page_file.read_text()
    assert not re.search(r"""(src|href)=["'](https?:|//)""", html)  # self-contained: nothing fetched
    errors: list[str] = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium_path(), args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.set_default_timeout(PAGE_TIMEOUT_MS)
            page.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
            page.on("pageerror", lambda error: errors.append(str(error)))
            page.goto(page_file.as_uri(), wait_until="load")
            page.wait_for_function("Array.from(document.images).every(i => i.complete)")
            images = page.evaluate("Array.from(document.images).map(i => [i.src.slice(0, 15), i.naturalWidth])")
            assert page.locator("h1").inner_text().startswith("hjepa report: sweep 1 (report-push)")
            page.get_by_text("Table V: Ablation study on Push task").wait_for()
            page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
        finally:
            browser.close()
    assert errors == []
    assert all(width > 0 for _, width in images), images
    kinds = [src for src, _ in images]
    assert kinds.count("data:image/gif;") == 2  # a rollout per planner on Push
    assert kinds.count("data:image/png;") == 3  # the fit's plot per factor: P, D, L
    # the Markdown twin links the same images, written beside it
    markdown = (report_dir / "report.md").read_text()
    linked = re.findall(r"\]\((report-files/[^)]+)\)", markdown)
    assert len(linked) == 5 and all((report_dir / name).stat().st_size > 0 for name in linked)
