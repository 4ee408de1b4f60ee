"""examples/quickstart.ipynb runs as written (README): nbclient executes it in a fresh
kernel against a live `hjepa serve` (its own process, with its local Ray and MLflow store) on a new
PostgreSQL database. The notebook submits its sweep, polls it until the runs end, reads them, reads
the 422 of an Eq. 15 fit the runs cannot answer and makes a one-factor fit they can."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from tests.e2e.conftest import make_service
from tests.e2e.test_restart import Server
from tests.service.conftest import PG_URL, create_pg_database, drop_pg_database

NOTEBOOK = Path(__file__).resolve().parents[2] / "examples" / "quickstart.ipynb"
CELL_TIMEOUT_S = 600  # the polling cell waits for the whole sweep; it has its own deadline


@pytest.fixture
def pg_database_url() -> Iterator[str]:
    name = create_pg_database("hjepa_test_notebook")
    try:
        yield PG_URL.format(name=name)
    finally:
        drop_pg_database(name)


def outputs(cell) -> str:
    return "".join(out.get("text", "") for out in cell.get("outputs", []))


# Slow: the server's start imports torch, Ray and MLflow and starts Ray, then a 9-job sweep runs for real.
@pytest.mark.slow
def test_the_quickstart_notebook_runs_against_a_live_service(tmp_path, monkeypatch, pg_database_url):
    monkeypatch.setenv("HJEPA_DATABASE_URL", pg_database_url)  # the server's database (Server copies the env)
    service = make_service(tmp_path / "data", database_url=pg_database_url)  # migrated, with a member's token
    log_path = tmp_path / "serve.log"
    server = Server(tmp_path / "data", "notebook", log_path)
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    try:
        server.wait_ready()
        monkeypatch.setenv("HJEPA_API_URL", server.url)  # what the kernel's Client.from_settings() reads
        monkeypatch.setenv("HJEPA_TOKEN", service.token)
        NotebookClient(notebook, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                       resources={"metadata": {"path": str(tmp_path)}}).execute()
    except Exception:
        print(log_path.read_text()[-3000:])
        raise
    finally:
        server.kill(signal.SIGTERM)
        service.db.dispose()

    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    errors = [out for cell in code for out in cell.get("outputs", []) if out.get("output_type") == "error"]
    assert not errors
    text = [outputs(cell) for cell in code]
    assert "signed in as e2e" in text[0]
    assert "4 runs, 9 new jobs" in text[1]
    assert "runs {'succeeded': 4}" in text[2].splitlines()[-1]
    assert len(text[3].splitlines()) == 1 + 4 and "succeeded" in text[3]
    assert "refused, HTTP 422:" in text[4] and "factor 'P' does not vary" in text[4]
    assert "4 runs" in text[5] and "effect of D:" in text[5]
    assert text[6].startswith("succeeded plot:")
