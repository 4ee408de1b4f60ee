"""`hjepa report` and `GET /sweeps/{id}/report` on stored runs in PostgreSQL.

A small study is stored through the real DB layer: a Reach scaling sweep (3 presets x 2 levels x 3
data fractions x 2 seeds, success drawn from a known Eq. 15) fitted through the API, so alpha_L (two
levels) is unidentified; a Push sweep of three planners x 3 seeds with stage times, probe figures and a
rollout GIF in its evaluation artifact; and a Push ablation sweep whose full-model cell is the same
spec as the Push sweep's hierarchical one. The report must show the stored numbers, and only them.
"""

from __future__ import annotations

import io
import statistics
import zipfile
from datetime import timedelta

import imageio.v3 as iio
import numpy as np
import pytest
import sqlalchemy as sa
from mlflow import MlflowClient

from hjepa_core.configs.sweep import SweepSpec
from service.cli import build_parser
from service.client import Client
from service.jobs.run_records import record_metrics
from service.jobs.states import JobStatus, RunStatus
from service.report import make_report, paper_tables
from service.report.collect import collect_report
from service.report.contents import NOT_RUN, Stat
from service.report.publish import HTML_FILE, MARKDOWN_FILE
from service.report.render_md import FILES_DIR
from service.sweeps import plan_sweep
from service.tables import Artifact, ExperimentSpecRecord, Job, Run, RunJob, Sweep, utcnow
from tests.service.helpers import submit
from tests.service.test_fits import mlflow_uri, settings  # noqa: F401 - fixtures
from workers.tracking import client_for, create_sweep_experiment, ensure_run

POSTGRES = pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
pytestmark = POSTGRES
PNG_MAGIC, GIF_MAGIC = b"\x89PNG\r\n\x1a\n", b"GIF8"
EPISODES = 100
PARAMS = {"nano": 1e5, "micro": 4e5, "mini": 1.6e6}  # the `params` metric each preset's runs report
TRAJECTORIES = 800
PUSH_SUCCESS = {"hierarchical": [0.6, 0.7, 0.8], "flat": [0.4, 0.5, 0.45], "mpc": [0.5, 0.55, 0.6]}  # by seed
ABLATED_SUCCESS = [0.2, 0.1]  # no_var_reg, seeds 0 and 1 (seed 1's model collapsed)
FULL_SUCCESS = [0.65, 0.75]  # the ablation sweep's full model, seeds 0 and 1: the same spec as hierarchical's
CODE = "0123456789abcdef0123456789abcdef01234567"
STAGE_SECONDS = {"collect": 600.0, "train": 3000.0, "evaluate": 360.0}


def failure(P: float, D: float, L: float) -> float:
    return 0.05 + 3.0 * P ** -0.25 + 2.0 * D ** -0.4 + 0.3 / L


def _spec(name, grid, seeds, **base) -> SweepSpec:
    base = {"data": {"trajectories": TRAJECTORIES}, "evaluation": {"episodes": EPISODES}} | base
    return SweepSpec.model_validate({"name": name, "seeds": seeds, "grid": grid, "base": base})


def finish(session, run_id: int, metrics: dict[str, float]) -> None:
    session.execute(sa.update(Run).where(Run.id == run_id).values(status=RunStatus.succeeded))
    record_metrics(session, [run_id], {"episodes": EPISODES, **metrics}, step=EPISODES)


def time_jobs(session, run_ids) -> None:
    start = utcnow() - timedelta(days=1)
    for job_id, stage in session.execute(sa.select(RunJob.job_id, RunJob.stage).where(RunJob.run_id.in_(run_ids))):
        session.execute(sa.update(Job).where(Job.id == job_id).values(
            status=JobStatus.succeeded, started_at=start, finished_at=start + timedelta(seconds=STAGE_SECONDS[stage])))


def write_gif(directory) -> bytes:
    (directory / "media").mkdir(parents=True)
    frames = np.zeros((3, 24, 48, 3), np.uint8)
    frames[:, :, 24:] = 200  # the goal panel
    for t in range(3):
        frames[t, 8:16, 4 + 6 * t: 10 + 6 * t] = 255
    path = directory / "media" / "episode_000_seed_7.gif"
    iio.imwrite(path, frames, extension=".gif", duration=100, loop=0)
    return path.read_bytes()


def store_reach_scaling(db, owner):
    """A Reach sweep over 3 presets x 2 levels x 3 fractions x 2 seeds, every run succeeded with a success
    drawn from a known Eq. 15 (its `params` and `trajectories` metrics as a train stage reports them)."""
    stored = submit(db, owner, plan_sweep(_spec(
        "reach-scaling", {"model.preset": list(PARAMS), "model.levels": [1, 2], "data.fraction": [0.0625, 0.25, 1.0]},
        [0, 1], task="reach")))
    rng = np.random.default_rng(0)
    with db.write() as session:
        specs = dict(session.execute(sa.select(Run.id, ExperimentSpecRecord.spec).join(
            ExperimentSpecRecord, ExperimentSpecRecord.spec_hash == Run.spec_hash).where(
            Run.id.in_(stored.run_ids))).all())
        for run_id in stored.run_ids:
            spec = specs[run_id]
            P, D, L = PARAMS[spec["model"]["preset"]], TRAJECTORIES * spec["data"]["fraction"], spec["model"]["levels"]
            finish(session, run_id, {"success_rate": rng.binomial(EPISODES, 1 - failure(P, D, L)) / EPISODES,
                                     "params": P, "trajectories": D})
    return stored


@pytest.fixture
def study(client, members, db, settings):  # noqa: F811 - the fixture imported above
    """The three sweeps stored (module doc), the Reach one fitted through the API; their ids and facts."""
    alice = members["alice"]
    reach = store_reach_scaling(db, alice.user)
    push = submit(db, alice.user, plan_sweep(_spec(
        "push-planners", {"planner.kind": ["hierarchical", "flat", "mpc"]}, [0, 1, 2], task="push",
        model={"preset": "micro", "levels": 2}, planner={"use_proposal": False})))  # the paper's plain CEM
    ablation = submit(db, alice.user, plan_sweep(_spec(
        "push-ablation", {"ablations.no_var_reg": [False, True]}, [0, 1], task="push",
        model={"preset": "micro", "levels": 2}, planner={"use_proposal": False})))
    gif, mlflow_runs = None, {}
    with db.write() as session:
        ids = push.run_ids + ablation.run_ids
        specs = dict(session.execute(sa.select(Run.id, ExperimentSpecRecord.spec).join(
            ExperimentSpecRecord, ExperimentSpecRecord.spec_hash == Run.spec_hash).where(Run.id.in_(ids))).all())
        rows = {r.id: r for r in session.execute(sa.select(Run.id, Run.seed, Run.spec_hash).where(Run.id.in_(ids)))}
        for run_id in push.run_ids:
            kind, seed = specs[run_id]["planner"]["kind"], rows[run_id].seed
            metrics = {"success_rate": PUSH_SUCCESS[kind][seed]}
            if kind != "mpc":
                metrics |= {"params": 4e5, "trajectories": TRAJECTORIES, "collapsed": 0.0, "rankme_l1": 20.0 + seed,
                            "probe_rank_corr": (seed + 1) / 10, "probe_contact": 0.6,
                            "probe_rank_corr_hierarchical": 0.9}  # the training probe: not shown where eval has one
            finish(session, run_id, metrics)
        for run_id in ablation.run_ids:
            spec, seed = specs[run_id], rows[run_id].seed
            ablated = spec["ablations"]["no_var_reg"]
            finish(session, run_id, {"success_rate": (ABLATED_SUCCESS if ablated else FULL_SUCCESS)[seed],
                                     "params": 4e5, "trajectories": TRAJECTORIES, "rankme_l1": 6.0 if ablated else 20.0 + seed,
                                     "collapsed": float(ablated and seed == 1)})
        time_jobs(session, push.run_ids)
        # the hierarchical push run of seed 2 (the best) has a rollout GIF in its evaluation artifact
        best = next(r for r in push.run_ids if specs[r]["planner"]["kind"] == "hierarchical" and rows[r].seed == 2)
        job_id = session.scalar(sa.select(RunJob.job_id).where(RunJob.run_id == best, RunJob.stage == "evaluate"))
        directory = settings.artifact_dir / "evaluation" / f"k{job_id}"
        gif = write_gif(directory)
        session.add(Artifact(job_id=job_id, name="evaluation", kind="evaluation", uri=directory.as_uri(),
                             checksum="sha256:0", size_bytes=len(gif)))
        # MLflow runs (as the scheduler makes them) of the push sweep's runs: the code version behind them
        mlflow = client_for(settings.mlflow_tracking_uri)
        experiment, name = create_sweep_experiment(mlflow, push.sweep_id)  # and recorded, as the service does
        session.execute(sa.update(Sweep).where(Sweep.id == push.sweep_id)
                        .values(mlflow_experiment_id=experiment, mlflow_experiment=name))
        for run_id in push.run_ids:
            mlflow_runs[run_id] = ensure_run(mlflow, experiment, f"t-{run_id}-{utcnow().timestamp()}", {
                "sweep": push.sweep_id, "owner": "alice", "spec_hash": rows[run_id].spec_hash,
                "seed": rows[run_id].seed, "code_version": CODE})
            session.execute(sa.update(Run).where(Run.id == run_id).values(mlflow_run_id=mlflow_runs[run_id]))
    fitted = client.post("/fits", json={"sweep_id": reach.sweep_id, "config": {"n_bootstrap": 60, "seed": 0}},
                         headers=alice.headers)
    assert fitted.status_code == 201, fitted.text
    return {"reach": reach, "push": push, "ablation": ablation, "gif": gif, "fit": fitted.json(), "best": best}


def _rows(report, number: str, label: str):
    table = next(t for t in report.tables if t.number == number)
    return [r for r in table.rows if r.label == label]


def test_the_report_shows_the_stored_numbers_beside_the_papers(db, settings, study):  # noqa: F811
    reach, push, ablation = study["reach"], study["push"], study["ablation"]
    ids = [reach.sweep_id, push.sweep_id, ablation.sweep_id]
    report = collect_report(db, settings, ids)
    assert [s.sweep_id for s in report.sweeps] == ids and report.sweeps[1].runs == 9

    # Table II: the paper's figure beside ours, mean ± σ over seeds, with what is behind it
    [hier_push] = _rows(report, "II", "Two-Level H-JEPA Planner (a model per task), Push")
    # one spec in both Push sweeps: seeds 0 and 1 are in both, one experiment each (the same stage jobs), so
    # the cell counts three seeds, from the first sweep's runs, and lists all five runs behind it
    three = PUSH_SUCCESS["hierarchical"]
    assert hier_push.paper == {paper_tables.SUCCESS: 71} and hier_push.ran and hier_push.pending == 0
    assert hier_push.ours[paper_tables.SUCCESS] == Stat(statistics.fmean(three), statistics.stdev(three), 3)
    assert hier_push.provenance.seeds == (0, 1, 2) and len(hier_push.provenance.spec_hashes) == 1
    assert len(hier_push.provenance.run_ids) == 5 and "micro L2 K4 D1" in hier_push.cell
    assert set(hier_push.provenance.code_versions) == {CODE, "not recorded"}  # the ablation sweep has no MLflow runs
    [mpc_reach] = _rows(report, "II", "Manual MPC, Reach")
    assert not mpc_reach.ran and mpc_reach.ours == {paper_tables.SUCCESS: NOT_RUN} and mpc_reach.paper[
        paper_tables.SUCCESS] == 92
    # the Reach sweep plans around the action proposal (the default in state mode): its cells are that row's,
    # not the paper's planner's, and its two-level models give a cell per preset
    assert not _rows(report, "II", "Two-Level H-JEPA Planner (a model per task), Reach")[0].ran
    assert len(_rows(report, "II", "Two-Level H-JEPA Planner + action proposal, Reach")) == 3
    [shared] = _rows(report, "II", "Two-Level H-JEPA Planner (one model, both tasks), Push")
    assert not shared.ran  # no model of these sweeps was trained on both tasks
    # Table I: the stage jobs' wall time (collect + train + evaluate), iterations to 50 %, σ across seeds
    [mpc_push] = _rows(report, "I", "Manual MPC (Push)")
    assert mpc_push.ours[paper_tables.TIME_H].mean == pytest.approx(STAGE_SECONDS["evaluate"] / 3600)
    assert mpc_push.ours[paper_tables.ITERATIONS] == 1  # the first MPC push run reached 0.5
    assert mpc_push.ours[paper_tables.CONSISTENCY] == pytest.approx(statistics.stdev(PUSH_SUCCESS["mpc"]))
    [jepa_push] = _rows(report, "I", "H-JEPA (Push)")
    hours = jepa_push.ours[paper_tables.TIME_H]  # the ablation sweep's full-model runs share those jobs
    assert hours.n == 3 and hours.mean == pytest.approx(sum(STAGE_SECONDS.values()) / 3600)
    # Tables III and IV: the Push hierarchical micro cell (K = 4, all the data) is one row of each; every other
    # row is the paper's alone, ours "not run"
    for number, ran in (("III", "Hierarchical K = 4"), ("IV", "100%")):
        table = next(t for t in report.tables if t.number == number)
        assert [r.label for r in table.rows if r.ran] == [ran]
        assert all(set(r.ours.values()) == {NOT_RUN} and r.provenance is None for r in table.rows if not r.ran)
    [k4] = _rows(report, "III", "Hierarchical K = 4")
    assert k4.ours[paper_tables.PARAMS_M] == pytest.approx(0.4) and k4.ours[paper_tables.LEVELS] == 2
    assert k4.ours[paper_tables.SIGMA] == pytest.approx(statistics.stdev(three)) and k4.paper[paper_tables.SIGMA] == 0.08
    [all_data] = _rows(report, "IV", "100%")
    assert all_data.ours[paper_tables.TRAJECTORIES] == TRAJECTORIES and all_data.paper[paper_tables.TRAJECTORIES] == "200k"
    # Table V in the paper's order, with the collapse detector's verdict per run
    table_v = next(t for t in report.tables if t.number == "V")
    assert [r.label for r in table_v.rows] == [r.label for r in paper_tables.TABLE_V.rows]
    [no_var] = _rows(report, "V", "No variance regularizer")
    assert no_var.ours[paper_tables.SUCCESS].mean == pytest.approx(statistics.fmean(ABLATED_SUCCESS))
    # beside RankMe its share of the full model's mean (the full row's seeds 0-2: RankMe 20, 21, 22)
    full_rank = 21.0
    assert no_var.ours[paper_tables.COLLAPSE] == (f"seed 0: no collapse (RankMe 6, {6 / full_rank:.0%} of the full "
                                                  f"model's {full_rank:.3g}); seed 1: collapsed (RankMe 6, "
                                                  f"{6 / full_rank:.0%} of the full model's {full_rank:.3g})")
    assert no_var.paper[paper_tables.COMMENT] == "Collapse observed in some runs"
    [full] = _rows(report, "V", "Full H-JEPA")
    assert "seed 2: no collapse (RankMe 22)" in full.ours[paper_tables.COLLAPSE]  # the reference: no share

    # the stored fit: its estimates as stored, a plot per factor, alpha_L unidentified and why
    [fit] = report.fits
    stored = study["fit"]["fit"]
    assert fit.fit_id == study["fit"]["id"] and fit.r2 == stored["r2"] and fit.n_points == 36
    by_name = {e.name: e for e in fit.params}
    assert by_name["alpha_P"].value == stored["params"]["alpha_P"]["value"]
    assert by_name["alpha_D"].lo == stored["params"]["alpha_D"]["lo"] and by_name["alpha_D"].identified
    assert not by_name["alpha_L"].identified and by_name["alpha_L"].value is None
    assert [p.name for p in fit.plots] == [f"fit-{fit.fit_id}-{f}.png" for f in "PDL"]
    assert all(p.data.startswith(PNG_MAGIC) for p in fit.plots) and fit.plot_note is None  # redrawn = stored
    assert any("alpha_L" in e.headline and "2 distinct values" in e.detail for e in fit.unidentified)
    assert any(w.headline == "Too few values of a factor" and w.detail.startswith("unidentified: factor L")
               for w in fit.warnings)
    assert {n.headline for n in report.not_fitted} == {f"Sweep {push.sweep_id} has no scaling-law fit",
                                                       f"Sweep {ablation.sweep_id} has no scaling-law fit"}

    # a rollout GIF per planner and task: embedded where the artifact has one, said why where not
    rollouts = {(r.planner, r.task): r for r in report.rollouts}
    assert rollouts["hierarchical", "push"].image.data == study["gif"]
    assert rollouts["hierarchical", "push"].provenance.run_ids == (study["best"],)
    assert rollouts["flat", "push"].image is None and "no rollout GIF" in rollouts["flat", "push"].note
    assert ("mpc", "push") in rollouts and ("hierarchical", "reach") in rollouts
    # the energy diagnostics per model: the evaluation's probe figures, per planner
    probes = [p for p in report.probes if p.task == "push"]
    assert {p.planner for p in probes} == {"hierarchical", "flat"} and all(p.source == "evaluation" for p in probes)
    assert {p.figures["probe_rank_corr"] for p in probes if p.planner == "flat"} == {0.1, 0.2, 0.3}
    assert report.probe_columns == ("probe_contact", "probe_rank_corr")
    # every run behind the numbers, with its spec hash, seed and code version
    lines = {line.run_id: line for line in report.runs}
    assert len(lines) == 36 + 9 + 4 and lines[study["best"]].code_version == CODE
    assert lines[study["best"]].wall_h == pytest.approx(sum(STAGE_SECONDS.values()) / 3600)
    assert "no wall/CPU/GPU-seconds or FLOPs fields" in report.compute_note

    # the same data, the same report (its key ignores only the time it was made)
    assert collect_report(db, settings, ids).key == report.key


def test_the_page_and_its_markdown_twin(db, settings, study):  # noqa: F811
    made = make_report(db, settings, [study["push"].sweep_id, study["ablation"].sweep_id], owner="alice", log=False)
    html, md = made.files[HTML_FILE].decode(), made.files[MARKDOWN_FILE].decode()
    assert made.mlflow == {"logged": False, "skipped": True}
    assert html.startswith("<!doctype html>") and "<script" not in html and 'src="http' not in html
    assert html.count("data:image/gif;base64,") == 1 and "Table V: Ablation study on Push task" in html
    assert "71" in html and "not run" in html and "seed 1: collapsed" in html
    # the twin: the same tables in Markdown, the images as files beside it
    gif = next(name for name in made.files if name.endswith(".gif"))
    assert gif.startswith(f"{FILES_DIR}/rollout-hierarchical-push-run") and f"]({gif})" in md
    assert "| Paper's row | Our cell | Success (%): paper | Success (%): ours |" in md
    assert "| Full H-JEPA |" in md and "No sweep of this report has a stored fit" in md


def test_served_logged_to_mlflow_and_written_by_the_cli(client, members, study, settings, tmp_path):  # noqa: F811
    bob = members["bob"]  # any member may read any sweep's report
    reach, push = study["reach"].sweep_id, study["push"].sweep_id
    url = f"/sweeps/{reach}/report"
    response = client.get(url, params={"also": [push]}, headers=bob.headers)
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "text/html; charset=utf-8"
    assert response.headers["x-report-mlflow"] == "logged" and "<h1>hjepa report: sweep" in response.text
    key = response.headers["x-report-key"]
    # logged as one "report" run in the fits-and-reports experiment, tagged with each sweep, once for the
    # same report; the sweeps' own experiments hold their runs only
    mlflow = MlflowClient(settings.mlflow_tracking_uri)
    recorded = {sweep_id: client.get(f"/sweeps/{sweep_id}", headers=bob.headers).json()["mlflow_experiment_id"]
                for sweep_id in (reach, push)}  # the experiments the service made (reach's: for this report)
    fits_experiment = mlflow.get_experiment(recorded[reach]).tags["hjepa.fits_experiment_id"]
    for sweep_id in (reach, push):
        [run] = mlflow.search_runs([fits_experiment], filter_string=f"tags.`hjepa.kind` = 'report' and "
                                                                    f"tags.`hjepa.sweep.{sweep_id}` = 'yes'")
        assert run.data.tags["spec_hash"] == key and run.data.tags["mlflow.user"] == "bob"
        assert {"report.html", "report.md", FILES_DIR} <= {a.path for a in mlflow.list_artifacts(run.info.run_id)}
        assert not mlflow.search_runs([recorded[sweep_id]], filter_string="tags.`hjepa.kind` = 'report'")
    again = client.get(url, params={"also": [push], "format": "md"}, headers=bob.headers)
    assert again.headers["x-report-key"] == key and again.text.startswith("# hjepa report")
    assert again.headers["content-type"] == "text/markdown; charset=utf-8"
    assert len(mlflow.search_runs([fits_experiment], filter_string="tags.`hjepa.kind` = 'report'")) == 1

    bundle = client.get(url, params={"format": "zip", "mlflow": "false"}, headers=bob.headers)
    assert bundle.headers["x-report-mlflow"] == "skipped"
    names = zipfile.ZipFile(io.BytesIO(bundle.content)).namelist()
    assert {HTML_FILE, MARKDOWN_FILE} <= set(names) and sum(n.endswith(".png") for n in names) == 3

    # refused: an unknown sweep (in the path or among `also`), no token, a bad format
    assert client.get("/sweeps/999999/report", headers=bob.headers).status_code == 404
    missing = client.get(url, params={"also": [999999]}, headers=bob.headers)
    assert missing.status_code == 404 and "sweep 999999 not found" in missing.text
    assert client.get(url).status_code == 401
    assert client.get(url, params={"format": "pdf"}, headers=bob.headers).status_code == 422

    # the CLI: the zip unpacked into DIR
    as_bob = Client("http://test", bob.token, http=client)
    args = build_parser("report").parse_args(["report", str(reach), str(push), "--out", str(tmp_path / "r"),
                                              "--no-mlflow"])
    assert args._run(args, client=as_bob) == 0
    written = sorted(p.relative_to(tmp_path / "r").as_posix() for p in (tmp_path / "r").rglob("*") if p.is_file())
    assert HTML_FILE in written and MARKDOWN_FILE in written
    assert sum(p.startswith(f"{FILES_DIR}/") for p in written) == 4  # 3 fit plots and 1 GIF
    assert build_parser("report").parse_args(["report", "1", "--out", "x"]).sweeps == [1]
    args = build_parser("report").parse_args(["report", "999999", "--out", str(tmp_path / "none")])
    assert args._run(args, client=as_bob) == 1
