"""`hjepa sweeps` and `hjepa logs`: the list verbs the API had and the CLI lacked."""

from __future__ import annotations

import json

from tests.service.helpers import sweep_yaml
from tests.service.test_cli import as_alice, cli  # noqa: F401 (as_alice is a fixture)


def test_sweeps_lists_what_was_submitted(as_alice, tmp_path, capsys):
    spec = tmp_path / "sweep.yaml"
    spec.write_text(sweep_yaml("listed", grid="{model.preset: [nano, micro]}", seeds="[0]"))
    assert cli(["submit", str(spec), "--json"], as_alice) == 0
    created = json.loads(capsys.readouterr().out)

    assert cli(["sweeps"], as_alice) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.split()[0] == str(created["sweep_id"]))
    assert "alice" in row and "listed" in row and "queued=2" in row
    assert out.rstrip().endswith("1 of 1 sweeps")

    assert cli(["sweeps", "--json"], as_alice) == 0
    page = json.loads(capsys.readouterr().out)
    assert [s["id"] for s in page["items"]] == [created["sweep_id"]]


def test_logs_prints_a_job_log_and_names_a_missing_job(as_alice, tmp_path, capsys):
    spec = tmp_path / "sweep.yaml"
    spec.write_text(sweep_yaml("logged"))
    assert cli(["submit", str(spec), "--json"], as_alice) == 0
    capsys.readouterr()
    job = as_alice.request("GET", "/jobs")["items"][0]["id"]
    assert cli(["logs", str(job)], as_alice) == 0
    assert capsys.readouterr().out == ""  # a queued job has printed nothing yet

    assert cli(["logs", "999999"], as_alice) == 1
    assert "HTTP 404" in capsys.readouterr().err
