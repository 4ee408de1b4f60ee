"""Scaling-law fits over stored runs (the service part), on SQLite and PostgreSQL.

A sweep over model preset x levels x data fraction is stored through the real DB layer, its runs
marked succeeded with success rates drawn from a known law (Eq. 15) with binomial noise over their
evaluation episodes; POST /fits must recover that law, store it, serve it and its plot back, log it
to MLflow, and refuse bad requests with a 4xx naming the problem, writing nothing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import sqlalchemy as sa
from mlflow import MlflowClient

from hjepa_core.configs.model import AblationConfig, ModelConfig
from hjepa_core.configs.sweep import SweepSpec
from hjepa_core.data import prefix_count
from hjepa_core.envs import STATE_DIM
from hjepa_core.models import parameter_count
from service import fits
from service.cli import build_parser
from service.client import Client
from service.tables import Fit, Run
from service.jobs.run_records import record_metrics
from service.settings import Settings
from service.jobs.states import RunStatus
from service.sweeps import plan_sweep
from tests.service.conftest import API_LIMITS
from tests.service.helpers import row_counts, submit
from workers.tracking import experiment_name

BOOTSTRAP = 100
EPISODES = 200
TRAJECTORIES = 6400
# The truth: 1 - success = epsilon + a_P P^-alpha_P + a_D D^-alpha_D + a_L L^-alpha_L
TRUTH = {"epsilon": 0.05, "a_P": 3.0, "alpha_P": 0.25, "a_D": 2.0, "alpha_D": 0.4, "a_L": 0.3, "alpha_L": 1.0}
GRID = {"model.preset": ["nano", "micro", "small"], "model.levels": [1, 2, 3],
        "data.fraction": [1 / 64, 1 / 16, 1 / 4, 1.0]}
FIT_BODY = {"config": {"n_bootstrap": BOOTSTRAP, "seed": 0}}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def failure_rate(P: float, D: float, L: float) -> float:
    t = TRUTH
    return t["epsilon"] + t["a_P"] * P ** -t["alpha_P"] + t["a_D"] * D ** -t["alpha_D"] + t["a_L"] * L ** -t["alpha_L"]


@pytest.fixture(scope="module")
def law_sweep():
    """The sweep's plan (pure) and, per cell, its true factors P, D, L (computed once per module)."""
    spec = SweepSpec.model_validate({
        "name": "scaling", "seeds": [0, 1], "grid": GRID,
        "base": {"task": "reach", "data": {"trajectories": TRAJECTORIES}, "evaluation": {"episodes": EPISODES}}})
    plan = plan_sweep(spec)
    factors = []
    for run in plan.runs:
        model, ablations = ModelConfig.model_validate(run.spec["model"]), AblationConfig()
        if model.obs_mode == "state":  # the trainer takes the state size from the data: the env's
            model = model.model_copy(update={"state_dim": STATE_DIM})
        factors.append((float(parameter_count(model, ablations)),
                        float(prefix_count(run.spec["data"]["fraction"], TRAJECTORIES)), float(model.levels)))
    return plan, factors


@pytest.fixture(scope="module")
def mlflow_uri(tmp_path_factory) -> str:
    """One local MLflow store for the module (creating one takes seconds)."""
    return f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"


@pytest.fixture
def settings(db_url, tmp_path, mlflow_uri):
    return Settings(database_url=db_url, data_dir=tmp_path / "data", mlflow_tracking_uri=mlflow_uri, **API_LIMITS)


def store_law_sweep(db, owner, law_sweep, seed: int = 0, succeeded=None) -> tuple[int, list[int]]:
    """Store the sweep; mark its runs succeeded (all, or those whose index `succeeded` accepts) with
    success rates ~ Binomial(episodes, 1 - failure) / episodes."""
    plan, factors = law_sweep
    stored = submit(db, owner, plan)
    rng = np.random.default_rng(seed)
    with db.write() as session:
        for index, (run_id, (P, D, L)) in enumerate(zip(stored.run_ids, factors, strict=True)):
            if succeeded is not None and not succeeded(index):
                continue
            success = rng.binomial(EPISODES, 1.0 - failure_rate(P, D, L)) / EPISODES
            session.execute(sa.update(Run).where(Run.id == run_id).values(status=RunStatus.succeeded))
            record_metrics(session, [run_id], {"success_rate": success, "episodes": EPISODES, "loss": 0.1},
                           step=EPISODES)
    return stored.sweep_id, stored.run_ids


def post_fit(client, member, **body):
    return client.post("/fits", json={**FIT_BODY, **body}, headers=member.headers)


def test_round_trip_recovers_the_law_and_serves_it_back(client, members, db, law_sweep, mlflow_uri):
    alice, bob = members["alice"], members["bob"]
    sweep_id, run_ids = store_law_sweep(db, alice.user, law_sweep)

    response = post_fit(client, bob, sweep_id=sweep_id, name="eq15")  # any member may fit
    assert response.status_code == 201, response.text
    stored = response.json()
    fit = stored["fit"]
    assert stored["owner"] == "bob" and stored["sweep_id"] == sweep_id and stored["name"] == "eq15"
    assert stored["run_ids"] == run_ids and fit["n_points"] == len(run_ids) == 72
    assert fit["target"] == "success_rate" and fit["transform"] == "1-x" and fit["factors"] == ["P", "D", "L"]
    assert fit["n_bootstrap"] == BOOTSTRAP and fit["convergence"]["converged"] is True
    # roughly recovered (a single noisy dataset; interval calibration is tested in tests/core): the law
    # reproduces the true failure rates far inside one run's noise (sd ~0.035), each factor's effect
    # (its drop in failure across the sweep) is close, the exponents are near, most intervals cover
    _, factors = law_sweep
    x = np.array(factors)
    fitted = 1 - np.array(stored["table"]["success_rate"]) - np.array(fit["residuals"])  # y - residual
    assert np.abs(fitted - [failure_rate(*f) for f in factors]).max() < 0.05
    for i, f in enumerate("PDL"):
        a, alpha = TRUTH[f"a_{f}"], TRUTH[f"alpha_{f}"]
        true_effect = a * (x[:, i].min() ** -alpha - x[:, i].max() ** -alpha)
        assert fit["effects"][f]["value"] == pytest.approx(true_effect, abs=0.04), f
    assert 0.2 < fit["params"]["alpha_D"]["value"] < 0.8 and 0.5 < fit["params"]["alpha_L"]["value"] < 2
    covered = [name for name, truth in TRUTH.items() if fit["params"][name]["lo"] <= truth <= fit["params"][name]["hi"]]
    assert len(covered) >= 4 and all(est["identified"] for est in fit["params"].values()), fit["params"]
    assert stored["table"]["P"] == [f[0] for f in factors] and stored["table"]["D"] == [f[1] for f in factors]
    assert stored["selection"] == {"matched": 72, "succeeded": 72, "used": 72, "by_status": {"succeeded": 72},
                                   "factors": {"fitted": ["P", "D", "L"], "chosen": True, "constant": {},
                                               "note": "factors P, D, L: those of P, D, L that vary over the 72 "
                                                       "runs"}}

    again = client.get(f"/fits/{stored['id']}", headers=alice.headers)
    assert again.status_code == 200 and again.json() == stored
    latest = client.get(f"/sweeps/{sweep_id}/fit", headers=alice.headers)
    assert latest.status_code == 200 and latest.json()["id"] == stored["id"]

    plot = client.get(stored["plot_url"], headers=alice.headers)
    assert plot.status_code == 200 and plot.headers["content-type"] == "image/png"
    assert plot.content.startswith(PNG_MAGIC) and len(plot.content) > 10_000

    with db.read() as session:  # SQL holds the estimates, their intervals, the diagnostics, the runs
        row = session.get(Fit, stored["id"])
        assert row.run_ids == run_ids and row.parameters["alpha_L"] == fit["params"]["alpha_L"]["value"]
        assert row.intervals["params"]["alpha_L"]["hi"] == fit["params"]["alpha_L"]["hi"]
        assert row.diagnostics["fit"]["r2"] == fit["r2"] and row.spec["sweep_id"] == sweep_id

    assert stored["mlflow"]["logged"] is True, stored["mlflow"]
    tracked = MlflowClient(tracking_uri=stored["mlflow"]["tracking_uri"]).get_run(stored["mlflow"]["run_id"])
    assert tracked.data.metrics["fit/alpha_P"] == pytest.approx(fit["params"]["alpha_P"]["value"])
    assert tracked.data.tags["sweep"] == str(sweep_id) and tracked.data.params["target"] == "success_rate"
    assert tracked.data.tags["mlflow.user"] == "bob"
    assert tracked.info.run_name == f"fit 1-success_rate ~ P + D + L (sweep {sweep_id})"
    assert tracked.data.tags[f"hjepa.sweep.{sweep_id}"] == "yes"  # what the sweep's experiment links to
    recorded = client.get(f"/sweeps/{sweep_id}", headers=alice.headers).json()
    # the fits-and-reports experiment, not the sweep's (whose runs table lists its runs only)
    assert tracked.info.experiment_id == stored["mlflow"]["experiment_id"] != recorded["mlflow_experiment_id"]
    assert stored["mlflow"]["experiment"].startswith("hjepa/fits and reports")
    sweep_experiment = MlflowClient(tracking_uri=mlflow_uri).get_experiment(recorded["mlflow_experiment_id"])
    assert sweep_experiment.tags["hjepa.fits_experiment_id"] == tracked.info.experiment_id
    assert f"#/experiments/{tracked.info.experiment_id}/runs?searchFilter=" in sweep_experiment.tags["mlflow.note.content"]
    # the sweep's name is in its experiment's (with (N) where the store had the name)
    assert recorded["mlflow_experiment"].startswith(experiment_name(sweep_id, recorded["name"]))
    artifacts = {a.path for a in MlflowClient(tracking_uri=mlflow_uri).list_artifacts(tracked.info.run_id)}
    assert {"plot.png", "fit.json"} <= artifacts

    second = post_fit(client, alice, sweep_id=sweep_id, factors=["P", "D"])  # the sweep's fit is the latest
    assert second.status_code == 201, second.text
    assert client.get(f"/sweeps/{sweep_id}/fit", headers=bob.headers).json()["id"] == second.json()["id"]
    listed = client.get("/fits", params={"sweep_id": sweep_id}, headers=bob.headers).json()
    assert listed["total"] == 2 and [f["id"] for f in listed["items"]] == [second.json()["id"], stored["id"]]


def test_a_run_filter_fits_the_matching_finished_runs_only(client, members, db, law_sweep):
    alice = members["alice"]
    finished = lambda i: i % 6 != 5  # noqa: E731
    sweep_id, run_ids = store_law_sweep(db, alice.user, law_sweep, succeeded=finished)
    response = post_fit(client, alice, runs={"spec": ["model.levels=2"], "owner": "alice"}, factors=["P", "D"])
    assert response.status_code == 201, response.text
    stored = response.json()
    level2 = [i for i, run in enumerate(law_sweep[0].runs) if run.params["model.levels"] == 2]
    used = [run_ids[i] for i in level2 if finished(i)]
    assert stored["sweep_id"] is None and stored["request"]["runs"]["spec"] == ["model.levels=2"]
    assert stored["run_ids"] == used and stored["fit"]["n_points"] == len(used) < len(level2) == 24
    assert stored["selection"] == {"matched": 24, "succeeded": len(used), "used": len(used),
                                   "by_status": {"queued": 24 - len(used), "succeeded": len(used)},
                                   "factors": {"fitted": ["P", "D"], "chosen": False, "constant": {}}}
    assert set(stored["table"]["P"]) == {law_sweep[1][i][0] for i in level2}
    # a filter fit of some of the sweep's runs is a fit of the sweep: its latest
    assert stored["sweep_ids"] == [sweep_id]
    latest = client.get(f"/sweeps/{sweep_id}/fit", headers=alice.headers)
    assert latest.status_code == 200 and latest.json()["id"] == stored["id"]
    # any spec path or metric can be a factor
    by_path = post_fit(client, alice, sweep_id=sweep_id, factors=["spec.data.fraction", "spec.model.levels"])
    assert by_path.status_code == 201, by_path.text
    assert by_path.json()["table"]["spec.model.levels"][:3] == [1.0, 1.0, 1.0]


def test_a_run_filter_can_span_several_sweeps(client, members, db, law_sweep):
    alice = members["alice"]
    first, first_runs = store_law_sweep(db, alice.user, law_sweep, seed=1)
    second, second_runs = store_law_sweep(db, alice.user, law_sweep, seed=2)
    level1 = {"spec": ["model.levels=1"]}
    one = post_fit(client, alice, runs={**level1, "sweep_ids": [second]}, factors=["P", "D"])
    both = post_fit(client, alice, runs={**level1, "sweep_ids": [first, second]}, factors=["P", "D"])
    assert one.status_code == both.status_code == 201, (one.text, both.text)
    level1_index = [i for i, run in enumerate(law_sweep[0].runs) if run.params["model.levels"] == 1]
    assert one.json()["run_ids"] == [second_runs[i] for i in level1_index]
    assert both.json()["run_ids"] == [first_runs[i] for i in level1_index] + [second_runs[i] for i in level1_index]
    # A fit across sweeps is one run, in the fits-and-reports experiment, tagged with both sweeps; each
    # sweep's experiment holds its own runs only
    logged = both.json()["mlflow"]
    assert logged["sweep_ids"] == [first, second]
    mlflow = MlflowClient(tracking_uri=logged["tracking_uri"])
    run = mlflow.get_run(logged["run_id"])
    assert run.info.experiment_id == logged["experiment_id"]
    assert run.data.tags["hjepa.kind"] == "fit" and "fit/alpha_P" in run.data.metrics
    assert run.data.tags["hjepa.sweeps"] == f"{first},{second}"
    for sweep_id in (first, second):
        found = mlflow.search_runs([logged["experiment_id"]], filter_string=f"tags.`hjepa.sweep.{sweep_id}` = 'yes'")
        assert logged["run_id"] in {r.info.run_id for r in found}
        recorded = client.get(f"/sweeps/{sweep_id}", headers=alice.headers).json()["mlflow_experiment_id"]
        assert not mlflow.search_runs([recorded], filter_string="tags.`hjepa.kind` = 'fit'")


def test_a_metric_named_as_mlflow_shows_it_selects_and_fits_the_stored_one(client, members, db, law_sweep):
    alice = members["alice"]
    sweep_id, run_ids = store_law_sweep(db, alice.user, law_sweep, seed=3)
    plain = post_fit(client, alice, sweep_id=sweep_id, factors=["P", "D"], runs={"metric": ["success_rate>=0"]})
    named = post_fit(client, alice, sweep_id=sweep_id, factors=["P", "D"], target="eval/success_rate",
                     runs={"metric": ["eval/success_rate>=0"]})
    assert plain.status_code == named.status_code == 201, (plain.text, named.text)
    assert named.json()["run_ids"] == plain.json()["run_ids"] and named.json()["request"]["target"] == "success_rate"
    assert named.json()["fit"]["params"] == plain.json()["fit"]["params"]


def test_bad_requests_name_the_problem_and_write_nothing(client, members, db, law_sweep):
    alice = members["alice"]
    before = row_counts(db)["fits"]

    def refused(status: int, needle: str, headers=alice.headers, **body) -> None:
        response = client.post("/fits", json={**FIT_BODY, **body}, headers=headers)
        assert response.status_code == status, response.text
        assert needle in json.dumps(response.json()), response.text

    refused(404, "sweep 999 not found", sweep_id=999)
    refused(422, "give sweep_id, runs")
    refused(422, "n_bootstrap", sweep_id=1, config={"n_bootstrap": fits.MAX_BOOTSTRAP + 1})
    refused(422, "has no field 'nope'", sweep_id=1, factors=["spec.model.nope"])
    refused(422, "extra_forbidden", sweep_id=1, colour="blue")
    refused(401, "", headers={"Authorization": "Bearer wrong"}, sweep_id=1)

    # a sweep whose runs have not finished yet: 409, try again later
    sweep_id, _ = store_law_sweep(db, alice.user, law_sweep, succeeded=lambda i: False)
    refused(409, "none of the 72 selected runs has succeeded yet (72 queued)", sweep_id=sweep_id)
    # too few finished runs for 7 parameters
    few_id, _ = store_law_sweep(db, alice.user, law_sweep, succeeded=lambda i: i % 12 == 0)
    refused(422, "too few runs: 6 runs for 7 parameters", sweep_id=few_id)

    full_id, run_ids = store_law_sweep(db, alice.user, law_sweep)
    refused(422, "target metric 'succes' is missing on 72 of 72 runs", sweep_id=full_id, target="succes")
    refused(422, "factor 'Q' is neither P, D, L, spec.PATH nor a metric", sweep_id=full_id, factors=["Q", "P"])
    refused(422, "factor 'spec.model.preset' is not a number", sweep_id=full_id, factors=["spec.model.preset"])
    refused(422, "factor 'spec.data.trajectories' does not vary", sweep_id=full_id,
            factors=["P", "spec.data.trajectories"])
    refused(422, "no runs match the selection", sweep_id=full_id, runs={"spec": ["model.preset=base"]})
    refused(422, "expected PATH=VALUE", sweep_id=full_id, runs={"spec": ["nonsense"]})
    with db.write() as session:  # a metric factor with a zero: a power law needs x > 0
        for i, run_id in enumerate(run_ids):
            record_metrics(session, [run_id], {"steps": float(i % 3)})
    refused(422, "factor 'steps' has non-positive values", sweep_id=full_id, factors=["P", "steps"])
    refused(422, "information weights need a rate", sweep_id=full_id, target="episodes", transform="x", factors=["P"])
    assert row_counts(db)["fits"] == before == 0

    assert client.get("/fits/12345", headers=alice.headers).status_code == 404
    assert client.get("/fits/12345/plot.png", headers=alice.headers).status_code == 404
    assert client.get("/sweeps/999/fit", headers=alice.headers).json()["detail"] == "sweep 999 not found"
    assert client.get(f"/sweeps/{full_id}/fit", headers=alice.headers).status_code == 404
    assert client.get("/fits/1", headers={"Authorization": "Bearer wrong"}).status_code == 401


def test_mlflow_unreachable_still_stores_the_fit_with_a_note(members, db, law_sweep, settings):
    from fastapi.testclient import TestClient

    from service.api.main import create_app

    if not db.is_sqlite:
        pytest.skip("the note does not depend on the database; once is enough")
    down = settings.model_copy(update={"mlflow_tracking_uri": "http://127.0.0.1:9"})  # nothing listens there
    sweep_id, _ = store_law_sweep(db, members["alice"].user, law_sweep)
    with TestClient(create_app(down, db=db)) as client:
        response = post_fit(client, members["alice"], sweep_id=sweep_id, config={"n_bootstrap": 20})
        assert response.status_code == 201, response.text
        stored = response.json()
        assert stored["mlflow"]["logged"] is False and "MLflow unreachable" in stored["mlflow"]["error"]
        assert client.get(stored["plot_url"], headers=members["alice"].headers).content.startswith(PNG_MAGIC)


def test_cli_fits_a_sweep_through_the_api(client, members, db, law_sweep, tmp_path, capsys):
    if not db.is_sqlite:
        pytest.skip("the CLI only talks HTTP; the database was covered above")
    sweep_id, run_ids = store_law_sweep(db, members["alice"].user, law_sweep)
    as_alice = Client("http://test", members["alice"].token, http=client)

    def cli(*argv: str) -> int:
        args = build_parser("fit").parse_args(["fit", *argv])
        return args._run(args, client=as_alice)

    png = tmp_path / "fit.png"
    assert cli(str(sweep_id), "--bootstrap", "50", "--json", "--plot", str(png)) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["params"]) == set(TRUTH) and out["n_points"] == 72 and out["sweep_id"] == sweep_id
    assert {"value", "lo", "hi"} <= set(out["params"]["alpha_P"]) and out["run_ids"] == run_ids
    assert png.read_bytes().startswith(PNG_MAGIC)

    assert cli(str(sweep_id), "--factors", "P,D", "--bootstrap", "30", "--no-loo") == 0
    text = capsys.readouterr().out
    assert f"of sweep {sweep_id}: 72 of 72 runs" in text and "alpha_D" in text and "fit of 1 - success_rate" in text

    assert cli("999") == 1
    assert "HTTP 404" in capsys.readouterr().err
    assert cli(str(sweep_id), "--episodes", "n") == 2


def test_factor_values_come_from_metrics_first_then_the_spec():
    spec = {"model": ModelConfig(preset="nano", obs_mode="pixels").model_dump(mode="json"),
            "ablations": AblationConfig(no_level2=True).model_dump(mode="json"),
            "data": {"fraction": 0.3, "trajectories": 10}, "evaluation": {"episodes": 30}}
    assert fits.factor_value("P", 1, spec, {"params": 1234.0}) == 1234.0  # a stage that stored P wins
    assert fits.factor_value("P", 1, spec, {}) == parameter_count(ModelConfig(preset="nano", obs_mode="pixels"),
                                                                  AblationConfig(no_level2=True))
    assert fits.factor_value("D", 1, spec, {"trajectories": 2.0}) == 2.0  # the train stage's D wins
    assert fits.factor_value("D", 1, spec, {}) == 3.0  # a row stored before: the first 0.3 x 10 trajectories
    assert fits.factor_value("L", 1, spec, {}) == 1.0  # no_level2 builds one level
    assert fits.episodes(spec, {}) == 30.0 and fits.episodes(spec, {"episodes": 50.0}) == 50.0


def test_cli_fits_runs_across_sweeps_and_filters(client, members, db, law_sweep, capsys):
    if not db.is_sqlite:
        pytest.skip("the CLI only talks HTTP; the database was covered above")
    first, first_runs = store_law_sweep(db, members["alice"].user, law_sweep, seed=1)
    second, second_runs = store_law_sweep(db, members["alice"].user, law_sweep, seed=2)
    as_alice = Client("http://test", members["alice"].token, http=client)

    def cli(*argv: str) -> int:
        args = build_parser("fit").parse_args(["fit", *argv])
        return args._run(args, client=as_alice)

    assert cli(str(first), str(second), "--bootstrap", "20", "--no-loo", "--json") == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["n_points"] == 144 and sorted(out["run_ids"]) == sorted(first_runs + second_runs)
    assert out["sweep_id"] is None

    assert cli(str(first), str(second), "--owner", "alice", "--bootstrap", "20", "--no-loo") == 0
    assert f"of runs of sweeps {first}, {second}, owner alice: 144 of 144 runs" in capsys.readouterr().out

    assert cli(str(first), "--owner", "bob") == 1  # bob submitted nothing: no runs to fit
    assert "HTTP 422" in capsys.readouterr().err
    assert cli("--owner", "alice", "--csv", "x.csv") == 2  # a table or stored runs, not both

    listing = build_parser("fits").parse_args(["fits"])
    assert listing._run(listing, client=as_alice) == 0
    rows = capsys.readouterr().out.splitlines()
    newest = rows[1].split()
    assert newest[1:3] == [f"{first},{second}", "alice"] and newest[4] == "144"  # across sweeps: both named
    assert newest[5] == "P,D,L" and "alpha_P=" in rows[1] and rows[-1] == "2 of 2 fits"
    only_first = build_parser("fits").parse_args(["fits", "--sweep", str(first), "--json"])
    assert only_first._run(only_first, client=as_alice) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed["total"] == 2 and all(item["sweep_ids"] == [first, second] for item in listed["items"])


def test_the_default_factors_are_those_that_vary_and_a_constant_one_is_refused_with_what_works(
        client, members, db, law_sweep):
    """Runs of one level (L is 2 in each): a fit with no factors fits P and D and says that L was left
    out; asking for P, D, L names L and the factors that would work, and stores nothing."""
    alice = members["alice"]
    sweep_id, _ = store_law_sweep(db, alice.user, law_sweep)
    one_level = {"sweep_ids": [sweep_id], "spec": ["model.levels=2"]}
    refused = post_fit(client, alice, runs=one_level, factors=["P", "D", "L"])
    assert refused.status_code == 422, refused.text
    [detail] = refused.json()["detail"]
    assert detail["loc"] == ["body", "factors", 2]
    assert detail["msg"] == ("factor 'L' does not vary: it is 2 in every one of the 24 runs, so its exponent cannot be "
                             "fitted; --factors P,D would work (they vary over these runs), or leave factors out to "
                             "fit those of P, D, L that vary")
    assert row_counts(db)["fits"] == 0

    chosen = post_fit(client, alice, runs=one_level)
    assert chosen.status_code == 201, chosen.text
    stored = chosen.json()
    assert stored["request"]["factors"] == stored["fit"]["factors"] == ["P", "D"] and "L" not in stored["table"]
    assert stored["selection"]["factors"] == {
        "fitted": ["P", "D"], "chosen": True, "constant": {"L": 2.0},
        "note": "factors P, D: those of P, D, L that vary over the 24 runs (L is 2 in every run, so it is left out)"}
    assert set(stored["fit"]["params"]) == {"epsilon", "a_P", "a_D", "alpha_P", "alpha_D"}


def test_an_identical_fit_is_returned_not_stored_twice(client, members, db, law_sweep):
    """The same request over the same runs, whoever asks and under whatever name: the stored fit, 200
    and `reused`; another request, or the same one once the runs changed, is a new fit."""
    alice, bob = members["alice"], members["bob"]
    sweep_id, run_ids = store_law_sweep(db, alice.user, law_sweep)
    first = post_fit(client, alice, sweep_id=sweep_id, name="mine")
    assert first.status_code == 201 and first.json()["reused"] is False
    again = post_fit(client, bob, sweep_id=sweep_id, name="bob's")
    assert again.status_code == 200 and again.headers["Location"] == f"/fits/{first.json()['id']}"
    assert again.json()["reused"] is True and again.json()["id"] == first.json()["id"]
    assert again.json()["owner"] == "alice" and again.json()["name"] == "mine"
    assert row_counts(db)["fits"] == 1
    other = post_fit(client, alice, sweep_id=sweep_id, factors=["P", "D"])
    assert other.status_code == 201 and other.json()["id"] != first.json()["id"]
    with db.write() as session:  # a run's result changes: the table differs, so does the fit
        record_metrics(session, [run_ids[0]], {"success_rate": 0.99}, step=EPISODES + 1)
    changed = post_fit(client, alice, sweep_id=sweep_id, name="mine")
    assert changed.status_code == 201 and changed.json()["id"] not in (first.json()["id"], other.json()["id"])
    assert row_counts(db)["fits"] == 3
    assert [f["id"] for f in client.get("/fits", headers=alice.headers).json()["items"]] == [
        changed.json()["id"], other.json()["id"], first.json()["id"]]
