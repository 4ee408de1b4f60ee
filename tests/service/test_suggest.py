"""`GET /sweeps/{id}/suggest` and `hjepa suggest` on PostgreSQL.

The law sweep of test_fits (72 runs over preset x levels x fraction, success drawn from a known
Eq. 15) is fitted through the API; the suggestion must use that fit's own bootstrap draws, price
each cell from the runs' stored stage times, and hand back sweep documents that `hjepa submit`
accepts and that make exactly the suggested cell. The ranking itself is tested against known
answers and random cells in tests/core/test_scaling_suggest.py.
"""

from __future__ import annotations

import json
from datetime import timedelta

import pytest
import sqlalchemy as sa
import yaml

from hjepa_core.configs.sweep import SweepSpec
from service import fits, suggestions
from service.cli import build_parser
from service.client import Client
from service.jobs.states import JobStatus
from service.tables import Job, RunJob, utcnow
from tests.service.test_fits import (  # noqa: F401 - fixtures
    FIT_BODY,
    law_sweep,
    mlflow_uri,
    settings,
    store_law_sweep,
)

POSTGRES = pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
TRAIN_SECONDS_PER_PARAM = 1e-4  # the stage times written for the runs: train wall = this x P
EVALUATE_SECONDS = 10.0


def ask(client, member, sweep_id, **params):
    return client.get(f"/sweeps/{sweep_id}/suggest", params=params, headers=member.headers)


def store_stage_times(db, run_ids, factors) -> None:
    """Every run's train and evaluate job succeeded, train taking TRAIN_SECONDS_PER_PARAM x P seconds."""
    start = utcnow() - timedelta(days=1)
    with db.write() as session:
        for run_id, (P, _, _) in zip(run_ids, factors, strict=True):
            for job_id, stage in session.execute(sa.select(RunJob.job_id, RunJob.stage).where(RunJob.run_id == run_id)):
                seconds = {"train": TRAIN_SECONDS_PER_PARAM * P, "evaluate": EVALUATE_SECONDS}.get(stage, 60.0)
                session.execute(sa.update(Job).where(Job.id == job_id).values(
                    status=JobStatus.succeeded, started_at=start, finished_at=start + timedelta(seconds=seconds)))


def cell_of(spec: dict, factors: list[str]) -> dict[str, float]:
    return {name: fits.factor_value(name, 0, spec, {}, i) for i, name in enumerate(factors)}


@POSTGRES
def test_suggestions_from_the_sweeps_fit_with_costs_and_documents(client, members, db, law_sweep, tmp_path,
                                                                   capsys):
    alice, bob = members["alice"], members["bob"]
    sweep_id, run_ids = store_law_sweep(db, alice.user, law_sweep)
    assert ask(client, bob, sweep_id).status_code == 409  # no fit yet
    stored = client.post("/fits", json={**FIT_BODY, "sweep_id": sweep_id}, headers=alice.headers).json()

    # no stage timings yet: ranking by cost is refused, by gain answered with the cost unknown
    refused = ask(client, bob, sweep_id, rank="gain_per_cpu_second")
    assert refused.status_code == 409 and refused.json()["detail"][0]["loc"] == ["query", "rank"]
    unpriced = ask(client, bob, sweep_id, n=1).json()
    assert unpriced["suggestions"][0]["cpu_seconds"] is None and "no stage timings" in unpriced["cost_note"]

    store_stage_times(db, run_ids, law_sweep[1])
    response = ask(client, bob, sweep_id, n=3)  # any member may ask
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["sweep_id"] == sweep_id and answer["fit_id"] == stored["id"] and answer["rank"] == "gain"
    assert answer["draws"] == FIT_BODY["config"]["n_bootstrap"] and answer["factors"] == ["P", "D", "L"]
    assert answer["y"] == "1-success_rate"
    # the stored fit's own draws: the widths it starts from are the stored intervals'
    for name, width in answer["widths_now"].items():
        est = stored["fit"]["params"][name]
        assert width == pytest.approx(est["hi"] - est["lo"], rel=1e-9), name
    # the cost: c * P^b fitted to the 72 runs' measured train + evaluate CPU-seconds (train reserves 2 CPUs)
    model = answer["cost_model"]
    assert model["measured_runs"] == 72 and 0 < model["exponent"] <= 1 and answer["cost_note"] is None

    table = stored["table"]
    fitted_cells = set(zip(table["P"], table["D"], table["L"], strict=True))
    found = answer["suggestions"]
    assert [s["rank"] for s in found] == [1, 2, 3] and len({json.dumps(s["cell"]) for s in found}) == 3
    assert found[0]["gain"] > 0
    for s in found:
        assert s["cpu_seconds"] == pytest.approx(s["runs"] * model["scale"] * s["cell"]["P"] ** model["exponent"])
        assert all(s["widths_after"][n] <= s["widths_now"][n] + 1e-12 for n in s["widths_now"])
        spec = SweepSpec.model_validate(s["sweep"])  # a ready sweep document ...
        expanded = spec.expand()
        assert len(expanded) == s["runs"] == 2  # the sweep's two seeds; its other axes are all cell axes
        for run, _ in expanded:  # ... that runs exactly the suggested cell
            assert cell_of(run.model_dump(mode="json"), answer["factors"]) == s["cell"]
            assert run.planner.kind == ("flat" if s["cell"]["L"] == 1 else "hierarchical")
        assert spec.grid == {} and spec.name.endswith(f"-suggested-{s['rank']}")
        ran = (s["cell"]["P"], s["cell"]["D"], s["cell"]["L"]) in fitted_cells
        assert spec.seeds == ([2, 3] if ran else [0, 1])  # the same seeds at a cell that ran: the same jobs

    per_cost = ask(client, bob, sweep_id, n=1, rank="gain_per_cpu_second").json()["suggestions"][0]
    assert per_cost["cpu_seconds"] <= found[0]["cpu_seconds"]  # cheaper or the same cell

    # the CLI: a table, --json, and --out documents that `hjepa submit` accepts
    as_bob = Client("http://test", bob.token, http=client)

    def cli(command: str, *argv: str) -> int:
        args = build_parser(command).parse_args([command, *argv])
        return args._run(args, client=as_bob)

    assert cli("suggest", str(sweep_id), "--n", "2", "--out", str(tmp_path / "next")) == 0
    text = capsys.readouterr().out
    assert f"sweep {sweep_id}, fit {stored['id']}" in text and "alpha_D" in text and " -> " in text
    assert "model.preset=" in text and "hjepa submit" in text
    written = sorted((tmp_path / "next").glob("*.yaml"))
    assert [p.name for p in written] == ["suggested-1.yaml", "suggested-2.yaml"]
    assert SweepSpec.from_file(written[0]).model_dump(mode="json") == found[0]["sweep"]
    assert cli("submit", str(written[0]), "--json") == 0
    created = json.loads(capsys.readouterr().out)
    assert created["runs"] == 2 and created["jobs_created"] >= 2

    assert cli("suggest", str(sweep_id), "--json", "--n", "1") == 0
    assert json.loads(capsys.readouterr().out)["suggestions"][0]["cell"] == found[0]["cell"]
    assert cli("suggest", "999") == 1 and "HTTP 404" in capsys.readouterr().err

    # a latest fit without draws cannot serve
    no_draws = {"config": {"n_bootstrap": 0, "leave_one_out": False}, "sweep_id": sweep_id}
    assert client.post("/fits", json=no_draws, headers=alice.headers).status_code == 201
    refused = ask(client, bob, sweep_id)
    assert refused.status_code == 409 and "no bootstrap draws" in refused.json()["detail"][0]["msg"]


@POSTGRES
def test_a_fit_across_sweeps_serves_each_and_a_factor_it_held_gets_cells_at_new_values(client, members, db,
                                                                                        law_sweep):
    """Two sweeps fitted together over their two-level runs (the default factors: P and D, L being 2 in
    each run): the fit is each sweep's latest, and each one's suggestions start with L at new values,
    1 then 3 (the third value identifies alpha_L), before the P, D cells the fit can rank."""
    alice = members["alice"]
    first, _ = store_law_sweep(db, alice.user, law_sweep, seed=1)
    second, _ = store_law_sweep(db, alice.user, law_sweep, seed=2)
    body = {**FIT_BODY, "runs": {"sweep_ids": [first, second], "spec": ["model.levels=2"]}}
    stored = client.post("/fits", json=body, headers=alice.headers)
    assert stored.status_code == 201, stored.text
    stored = stored.json()
    assert stored["sweep_id"] is None and stored["sweep_ids"] == [first, second]
    assert stored["request"]["factors"] == ["P", "D"]
    for sweep_id in (first, second):
        answer = ask(client, alice, sweep_id, n=4)
        assert answer.status_code == 200, answer.text
        answer = answer.json()
        assert answer["fit_id"] == stored["id"] and answer["held"] == {"L": [2.0]}
        found = answer["suggestions"]
        assert [s["cell"]["L"] for s in found[:2]] == [1.0, 3.0]
        assert [s["gain"] for s in found[:2]] == [0.5, 1.0] and found[1]["identifies"] == ["alpha_L"]
        for s in found[:2]:
            spec = SweepSpec.model_validate(s["sweep"])
            runs = [run for run, _ in spec.expand()]
            assert len(runs) == s["runs"] == 2 and all(r.model.levels == s["cell"]["L"] for r in runs)
            assert "--factors P,D,L" in s["notes"][0] and s["predicted"]["value"] is None
        assert all("L" not in s["cell"] or s["cell"]["L"] == 2.0 for s in found[2:])
        assert [s["rank"] for s in found] == [1, 2, 3, 4]


@POSTGRES
def test_no_fit_is_a_409_that_says_what_to_do_and_no_sweep_a_404(client, members, db, law_sweep):
    alice = members["alice"]
    sweep_id, _ = store_law_sweep(db, alice.user, law_sweep)
    response = ask(client, alice, sweep_id)
    assert response.status_code == 409
    detail = response.json()["detail"][0]
    assert detail["loc"] == ["path", "sweep_id"]
    assert f"sweep {sweep_id} has no fit" in detail["msg"] and f"hjepa fit {sweep_id}" in detail["msg"]
    assert ask(client, alice, 999_999).status_code == 404
    assert client.get(f"/sweeps/{sweep_id}/suggest").status_code == 401


@POSTGRES
@pytest.mark.parametrize(("params", "field"), [
    ({"n": 0}, "n"), ({"n": suggestions.MAX_SUGGESTIONS + 1}, "n"), ({"n": "three"}, "n"), ({"rank": "most"}, "rank"),
])
def test_bad_parameters_are_a_422_naming_the_field(client, members, params, field):
    response = ask(client, members["alice"], 1, **params)
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["query", field]


def test_the_cli_parses_its_flags():
    args = build_parser("suggest").parse_args(["suggest", "3", "--n", "5", "--rank", "gain_per_cpu_second",
                                               "--out", "next", "--json"])
    assert (args.sweep, args.n, args.rank, str(args.out), args.json) == (3, 5, "gain_per_cpu_second", "next", True)


def test_a_document_keeps_the_sweeps_other_axes_and_sets_the_planner_its_levels_call_for():
    spec = SweepSpec.model_validate({
        "name": "s", "seeds": [0, 4], "base": {"task": "reach", "model": {"preset": "micro", "levels": 2}},
        "grid": {"model.preset": ["nano", "micro"], "train.lr": [1e-3, 3e-4]}})
    document = suggestions.sweep_document(spec, {"model.preset": "mini", "data.fraction": 0.5, "model.levels": 1},
                                          [5, 6], 1)
    assert document["grid"] == {"train.lr": [1e-3, 3e-4]} and document["seeds"] == [5, 6]
    assert document["base"]["model"] == {"preset": "mini", "levels": 1} and document["base"]["planner"]["kind"] == "flat"
    assert document["base"]["data"]["fraction"] == 0.5
    assert yaml.safe_load(yaml.safe_dump(document)) == document
    assert {name for name in suggestions._presets(spec)} == {"nano", "micro", "mini"}  # the cpu ladder
