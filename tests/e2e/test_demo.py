"""`hjepa demo` end to end on tiny sweeps (the shipped ones take minutes): embedded service started,
sweeps submitted over HTTP, results table, the scaling fit's verdict, the MLflow UI command; run
again on the same data dir, it shows the same sweeps instead of repeating them."""

from __future__ import annotations

import re

from hjepa_core.configs.model import ModelConfig
from hjepa_core.models import parameter_count
from service.cli import main
from tests.e2e.specs import sweep_yaml


def test_the_demo_runs_sweeps_through_the_service_and_reports(tmp_path, capsys):
    push = tmp_path / "push.yaml"
    push.write_text(sweep_yaml("tiny-push", {"data.fraction": [0.5, 1.0]}, seeds=[0, 1], task="push"))
    reach = tmp_path / "reach.yaml"
    reach.write_text(sweep_yaml("tiny-reach", seeds=[0, 1]))
    args = ["demo", "--data-dir", str(tmp_path / "data"), "--sweep", str(push), "--sweep", str(reach), "--quiet"]

    assert main(args) == 0
    out = capsys.readouterr().out
    assert "sweep 1 tiny-push: 4 runs, 9 new jobs" in out and "sweep 2 tiny-reach: 2 runs" in out
    assert "sizing: tiny CPU runs: 4 trajectories of 16 steps at 16x16 pixels, 4 training steps" in out
    params = parameter_count(ModelConfig(preset="nano", image_size=16))
    rows = [line for line in out.splitlines() if line.startswith("  tiny-")]
    assert [line.split()[:2] for line in rows] == [["tiny-push", "fraction=0.5"], ["tiny-push", "fraction=1.0"],
                                                   ["tiny-reach", "default"]]
    for line in rows:
        assert f"{params:,}" in line and "2/2 seeds" in line
        assert re.search(r"\d\.\d\d ± \d\.\d\d", line)  # mean ± σ over the two seeds
    assert re.search(r"fraction=0\.5\s+[\d,]+\s+2\s+2", rows[0])  # D = 0.5 x 4 trajectories, L = 2
    assert "scaling fit (Eq. 15) over 4 finished push runs" in out
    verdict = out.split("scaling fit (Eq. 15)")[1].splitlines()[1]
    assert verdict.startswith("  no fit: ")  # one preset (P constant): the fit cannot run, and says why
    mlflow_db = (tmp_path / "data" / "mlflow.db").resolve()
    assert f"mlflow ui --backend-store-uri sqlite:///{mlflow_db}" in out

    assert main(args) == 0  # again: the same sweeps, shown, not run again
    again = capsys.readouterr().out
    assert "sweep 1 tiny-push: 4 runs (submitted by an earlier demo: shown again)" in again
    assert [line for line in again.splitlines() if line.startswith("  tiny-")] == rows
