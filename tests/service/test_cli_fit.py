"""`hjepa fit --csv`: the readable table, the --json schema, errors, and the benchmark command."""

import argparse
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import fit as fit_benchmark
from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, simulate_runs
from service.cli import main

CHINCHILLA = Path("/work/shared/reference/chinchilla_svg_extracted_data.csv")
CHINCHILLA_EPOCH = Path(__file__).resolve().parents[1] / "data" / "chinchilla_approach3.csv"  # see its README


@pytest.fixture(scope="module")
def runs_csv(tmp_path_factory) -> Path:
    table = simulate_runs(EQ15_EXAMPLE, 60, 200, np.random.default_rng(0))
    path = tmp_path_factory.mktemp("fit") / "runs.csv"
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["run", *table])
        for i in range(60):
            writer.writerow([f"run-{i}", *(table[c][i] for c in table)])
    return path


def _fit_json(capsys, *args) -> dict:
    assert main(["fit", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_json_schema(runs_csv, capsys):
    out = _fit_json(
        capsys, "--csv", str(runs_csv), "--target", "success", "--transform", "1-x", "--factors", "P,D,L",
        "--episodes", "episodes", "--bootstrap", "100", "--seed", "3",
    )
    assert set(out["params"]) == {"epsilon", "a_P", "a_D", "a_L", "alpha_P", "alpha_D", "alpha_L"}
    for est in out["params"].values():
        assert {"value", "lo", "hi"} <= set(est)
        assert est["lo"] <= est["value"] <= est["hi"]
    assert out["n_points"] == 60
    assert isinstance(out["warnings"], list)
    assert 0 < out["r2"] <= 1
    assert out["loo_rmse"] > 0 and out["convergence"]["converged"] is True
    assert out["n_bootstrap"] == 100 and out["config"]["seed"] == 3


def test_readable_table(runs_csv, capsys):
    args = ["fit", "--csv", str(runs_csv), "--target", "success", "--transform", "1-x", "--factors", "P,D,L"]
    assert main([*args, "--bootstrap", "50", "--no-loo"]) == 0
    text = capsys.readouterr().out
    assert "fit of 1 - success" in text
    for name in ("epsilon", "a_P", "alpha_L", "effect_D", "R^2", "converged: yes"):
        assert name in text


@pytest.mark.skipif(not CHINCHILLA.exists(), reason="shared reference table not on this machine")
def test_chinchilla_table_smoke(capsys, tmp_path):
    png = tmp_path / "fit.png"
    out = _fit_json(
        capsys, "--csv", str(CHINCHILLA), "--target", "loss", "--factors", "Model Size,Training FLOP",
        "--bootstrap", "50", "--no-loo", "--plot", str(png),
    )
    assert out["n_points"] == 245
    assert {"a_Model Size", "alpha_Training FLOP"} <= set(out["params"])
    assert out["r2"] > 0.5
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_objective_huber_log_on_the_chinchilla_runs(capsys):
    args = ["--csv", str(CHINCHILLA_EPOCH), "--target", "loss", "--factors", "N,D", "--bootstrap", "20", "--no-loo"]
    out = _fit_json(capsys, *args, "--objective", "huber-log")
    assert out["config"]["objective"] == "huber-log"
    assert abs(out["params"]["epsilon"]["value"] - 1.82) < 0.05 and abs(out["params"]["alpha_D"]["value"] - 0.37) < 0.03
    assert main(["fit", *args, "--objective", "wls"]) == 0
    assert "(objective wls)" in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:  # argparse: choices wls, huber-log
        main(["fit", *args, "--objective", "huber"])
    assert refused.value.code == 2 and "--objective" in capsys.readouterr().err


def test_the_fit_request_carries_the_objective_in_its_config():
    from pydantic import ValidationError

    from service.fits import FitRequest

    assert FitRequest(sweep_id=1).config.objective == "wls"
    assert FitRequest(sweep_id=1, config={"objective": "huber-log"}).config.objective == "huber-log"
    with pytest.raises(ValidationError, match="objective"):
        FitRequest(sweep_id=1, config={"objective": "l1"})


def test_bad_input_exits_2_with_the_problem_named(runs_csv, capsys):
    assert main(["fit", "--csv", str(runs_csv), "--target", "succes", "--factors", "P"]) == 2
    assert "target column 'succes' is missing" in capsys.readouterr().err
    assert main(["fit", "--csv", str(runs_csv), "--target", "success", "--factors", "run"]) == 2
    assert "factor column 'run' is not numeric" in capsys.readouterr().err
    assert main(["fit", "--csv", str(runs_csv), "--factors", "P"]) == 2
    assert "--target" in capsys.readouterr().err
    assert main(["fit", "--csv", "/nonexistent.csv", "--target", "y", "--factors", "P"]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_sweep_mode_needs_the_service(capsys):
    assert main(["fit"]) == 2
    assert "needs the service" in capsys.readouterr().err


def test_benchmark_reports_seconds():
    parser = argparse.ArgumentParser()
    fit_benchmark.add_arguments(parser)
    result = fit_benchmark.run(parser.parse_args(["--runs", "40", "--bootstrap", "30", "--no-loo"]))
    json.dumps(result)
    assert result["seconds"] > 0 and result["runs"] == 40 and result["bootstrap"] == 30
    assert result["converged"] is True
