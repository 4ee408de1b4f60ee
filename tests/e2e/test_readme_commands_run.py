"""Every `hjepa` command the README and the docs/ pages show, run as written against a live embedded
service: every command a reader copies must run with real arguments. `tests/service/test_readme_commands.py`
parses the same lines (README first, then docs/); this runs them.

The service: one `hjepa serve` per module (the README's line plus a free `--port`, through
`tests.e2e.test_restart.Server`) on a fresh data dir with the embedded defaults the README's lines
assume: SQLite, a local Ray, a local MLflow store. It is seeded with a real tiny sweep that runs to
completion (SEED: Reach in state mode, the nano preset, 30 training steps, 2 evaluation episodes) over
2 levels x 4 data fractions, so that Eq. 15 has the 8 settings of P, D and L that `hjepa fit SWEEP`
needs. Six copies of it under other names (every job shared, so they are done the moment they are
stored) give the sweep ids 2-7 that the pages' literal ids name: the README's tour runs on the demo's
sweeps 1-3 (`hjepa runs --sweep 1 --cells`, `hjepa fit 1 2 3 --spec task=reach`,
`hjepa report 1 2 3`), docs/report.md's `hjepa report 3 4 5 6 7` / `hjepa report 1 2 3 4 5 6 7`.

Placeholders: SWEEP is the seeded sweep, RUN its first run, JOB that run's train job, ARTIFACT that
run's evaluation artifact, DIR one output directory (`out`) for every line, so that
`hjepa submit DIR/suggested-1.yaml` submits what `hjepa suggest SWEEP --n 3 --out DIR` wrote.

Each line runs in-process through `service.cli.main`, as the other CLI tests run it, in a working
directory where `examples/` and `tests/data/` resolve as from the repository root, with
HJEPA_API_URL and HJEPA_TOKEN naming the live service and no other HJEPA_ setting but its data dir
(`hjepa token create --admin` runs without a token, as the README runs it before `export
HJEPA_TOKEN`). A `> FILE` redirection writes the command's stdout to FILE. Each line must exit 0 and
print what its check in CASES expects (a --json line: valid JSON with the expected keys). A line that
reads what another wrote (`Case.after`) runs that one first; each line runs once per module (the
README shows `hjepa report SWEEP --out DIR` twice).

How each README line is treated. CASES lists them all: a README line missing from CASES, or a CASES
line the README no longer shows, fails `test_every_readme_line_is_classified`, so no line is skipped
silently.

- serve: `hjepa serve` blocks, so it is the module's service itself: started from the README's words
  (plus `--port`, `--log-level warning`), checked to answer /health and /ready
  (`test_hjepa_serve_answers`), stopped (SIGTERM) at the module's end.
- run, in the default suite (~2 min with the server's start and the seed):
    the README's tour: sweeps, status 1 (each stage's job ids), logs JOB, runs --sweep 1 with --sort,
    --cells and --columns (a spec field outside the grid, a metric and a compute figure), fit 1 --json
    (the factors that vary), fit 1 2 3, fits, suggest 1, submit DIR/suggested-1.yaml, report 1 2 3
    hjepa models --json
    hjepa fit --csv my_runs.csv --target success --transform 1-x --factors P,D,L --json
        (my_runs.csv: a simulated Eq. 15 table of 60 runs with those columns, written first)
    hjepa fit --csv tests/data/chinchilla_approach3.csv --target loss --factors N,D --objective huber-log
    hjepa token create --admin alice
    hjepa submit examples/demo_sweep.yaml          (then cancelled through the API: 18 demo runs)
    hjepa status SWEEP --watch
    hjepa sweeps
    hjepa logs JOB
    hjepa artifacts RUN
    hjepa artifacts --download ARTIFACT --out DIR
    hjepa runs --sweep SWEEP --metric 'success_rate>=0.5'
    hjepa runs --sweep SWEEP --csv --columns params,trajectories,model.levels,success_rate > runs.csv
    hjepa fit --csv runs.csv --target success_rate --transform 1-x --factors params,trajectories,model.levels --json
        (the table the line before wrote, fitted offline under its own column names)
    hjepa cancel sweep SWEEP                        (the finished sweep: 0 runs change)
    hjepa retry sweep SWEEP                         (nothing failed: 0 jobs re-queued)
    hjepa fit SWEEP --json
    hjepa fit 1 2 3 --spec task=reach
    hjepa fit SWEEP --bootstrap 10000 --no-wait     (then awaited, so `hjepa fits` lists it)
    hjepa fits
    hjepa suggest SWEEP --n 3 --out DIR
    hjepa submit DIR/suggested-1.yaml               (then cancelled)
    hjepa report SWEEP --out DIR
    hjepa report 3 4 5 6 7 --out DIR
    hjepa report SWEEP --out DIR --no-mlflow
    hjepa study paper --scale cpu --dry-run
    hjepa report 1 2 3 4 5 6 7 --out DIR
- slow (@pytest.mark.slow, `bash scripts/test.sh --slow`), each run as written:
    hjepa collect --task reach --out data/reach     (the CPU recipe: 1,000 expert trajectories, state)
    hjepa train --dataset data/reach --out runs/reach             (3,000 steps: ~2.5 min)
    hjepa evaluate --checkpoint runs/reach/final.pt --planner hierarchical --seeds 0 1 2 3 4
    hjepa evaluate --checkpoint runs/reach/final.pt --split validation --seeds 1 --episodes 40
    hjepa evaluate --planner mpc --task push --episodes 20 --seeds 0 1 2 3 4
    hjepa study paper --scale cpu                   (218 runs: submitted, checked, cancelled)
    hjepa study paper --scale paper                 (250 runs: submitted, checked, cancelled)
"""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import json
import os
import re
import shlex
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from unittest import mock

import httpx
import numpy as np
import pytest

from service.cli import main
from service.client import Client
from tests.e2e.conftest import make_service
from tests.e2e.specs import sweep_yaml
from tests.e2e.test_restart import Server
from tests.service.test_readme_commands import readme_commands

REPO = Path(__file__).resolve().parents[2]
SEED_TIMEOUT_S = 420  # 17 stage jobs, with room for a loaded machine
DIR = "out"  # the README's DIR, relative to the working directory

# Reach, state observations, the nano model: 8 trainings of 30 steps and 8 evaluations of 2 episodes with a
# small CEM take about a minute here, most of it the stage jobs' fixed costs. P, D and L vary over 8 settings
# (the levels change P too) for the 7 parameters of Eq. 15. Success within 20 cm varies over these runs,
# where the env's 5 cm leaves every one at 0, and a target that does not vary is refused (nothing to fit).
SEED = sweep_yaml(
    "readme", {"model.levels": [1, 2], "data.fraction": [0.25, 0.5, 0.75, 1.0]},
    data={"trajectories": 40, "shard_size": 20, "episode_steps": 24, "obs_mode": "state"},
    train={"steps": 30, "batch_size": 32, "log_every": 30, "checkpoint_every": 30, "probe_states": 0,
           "device": "cpu"},
    planner={"kind": "flat", "device": "cpu", "cem": {"samples": 16, "iterations": 1}},
    evaluation={"episodes": 2, "media_episodes": 1, "diversity_goals": 0, "prediction_windows": 0,
                "success_threshold_m": 0.2},
)
COPIES = 6  # sweeps 2-7: the seed's runs again, so the README's literal sweep ids exist


@dataclass
class Result:
    rc: int
    out: str
    err: str

    def json(self):
        """The last stdout line as JSON (the --json commands print one object last)."""
        return json.loads(self.out.strip().splitlines()[-1])


@dataclass
class Live:
    """The running service, its seeded ids and the lines run so far (each once per module)."""

    server: Server
    token: str
    data_dir: Path
    workdir: Path
    sweep_id: int
    ids: dict[str, str] = field(default_factory=dict)
    results: dict[str, Result] = field(default_factory=dict)

    @functools.cached_property
    def api(self) -> Client:
        return Client(self.server.url, self.token)


@pytest.fixture(scope="module")
def live(tmp_path_factory) -> Iterator[Live]:
    """`hjepa serve` on a fresh data dir, a member's token, and the seed sweep submitted (not awaited)."""
    root = tmp_path_factory.mktemp("readme")
    service = make_service(root / "data")
    workdir = root / "work"
    workdir.mkdir()
    (workdir / "examples").symlink_to(REPO / "examples")
    (workdir / "tests").mkdir()
    (workdir / "tests" / "data").symlink_to(REPO / "tests" / "data")
    server = Server(root / "data", "readme", root / "serve.log")
    try:
        server.wait_ready()
        created = Client(server.url, service.token).submit_sweep(SEED)
        yield Live(server=server, token=service.token, data_dir=root / "data", workdir=workdir,
                   sweep_id=created["sweep_id"])
    finally:
        server.kill(signal.SIGTERM)
        service.db.dispose()


@pytest.fixture(scope="module")
def seeded(live) -> Live:
    """The seed sweep finished (every run succeeded), its copies stored, the placeholders filled."""
    api = live.api
    deadline = time.monotonic() + SEED_TIMEOUT_S
    while not set((sweep := api.sweep(live.sweep_id))["runs"]) <= {"succeeded", "failed", "cancelled"}:
        if time.monotonic() > deadline:
            pytest.fail(f"seed sweep unfinished: {sweep}\n{live.server.log_path.read_text()[-3000:]}")
        time.sleep(0.5)
    assert sweep["runs"] == {"succeeded": 8}, sweep
    success = {run["metrics"]["success_rate"] for run in api.runs(sweep_id=live.sweep_id)["items"]}
    assert len(success) > 1, f"success_rate {success} in every seed run: `hjepa fit SWEEP` has nothing to fit " \
                             "(widen SEED's success_threshold_m)"
    assert live.sweep_id == 1  # the README's literal ids 1-7: this sweep and its copies
    for copy in range(COPIES):
        created = api.submit_sweep(SEED.replace("name: readme", f"name: readme-copy-{copy + 1}", 1))
        assert created["jobs_created"] == 0 and created["sweep_id"] == live.sweep_id + copy + 1
    assert set(api.sweep(live.sweep_id + COPIES)["runs"]) == {"succeeded"}
    run = api.runs(sweep_id=live.sweep_id, limit=1)["items"][0]
    [train_job] = [job for job in api.run(run["id"])["jobs"] if job["stage"] == "train"]
    [evaluation] = [a for a in api.artifacts(run_id=run["id"])["items"] if a["kind"] == "evaluation"]
    live.ids = {"SWEEP": str(live.sweep_id), "RUN": str(run["id"]), "JOB": str(train_job["id"]),
                "ARTIFACT": str(evaluation["id"]), "DIR": DIR}
    return live


# -- running one README line ----------------------------------------------------------------------
def argv_of(line: str, ids: dict[str, str]) -> tuple[list[str], str | None]:
    """The line's arguments with the placeholders filled in, and the file a `> FILE` sends stdout to."""
    words = shlex.split(line)
    target = None
    if ">" in words:
        at = words.index(">")
        words, target = words[:at], words[at + 1]
    pattern = re.compile(r"\b(" + "|".join(map(re.escape, ids)) + r")\b") if ids else None
    filled = [pattern.sub(lambda m: ids[m.group(1)], word) if pattern else word for word in words[1:]]
    return filled, target


def run_line(live: Live, line: str) -> Result:
    """Run one README line once per module (a later call returns the first run's result)."""
    if line not in live.results:
        live.results[line] = _run(live, line)
    result = live.results[line]
    assert result.rc == 0, f"{line!r} exited {result.rc}\nstdout:\n{result.out[-3000:]}\nstderr:\n{result.err[-3000:]}"
    return result


def _run(live: Live, line: str) -> Result:
    case = CASES[line]
    for earlier in case.after:
        run_line(live, earlier)
    if case.setup:
        case.setup(live)
    argv, target = argv_of(line, live.ids)
    env = {"HJEPA_API_URL": live.server.url, "HJEPA_TOKEN": live.token, "HJEPA_DATA_DIR": str(live.data_dir)}
    out, err = io.StringIO(), io.StringIO()
    with mock.patch.dict(os.environ, env), contextlib.chdir(live.workdir), \
            contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        for name in [n for n in os.environ if (n.startswith("HJEPA_") and n not in env)
                     or (case.without_token and n == "HJEPA_TOKEN")]:
            del os.environ[name]  # only the live service's settings (restored afterwards)
        try:
            rc = main(argv)
        except SystemExit as exit_:  # argparse refusing the line
            rc = exit_.code if isinstance(exit_.code, int) else 1
    result = Result(rc, out.getvalue(), err.getvalue())
    if target:
        (live.workdir / target).write_text(result.out)
    return result


# -- what each line must print --------------------------------------------------------------------
def write_simulated_runs(live: Live) -> None:
    """my_runs.csv for `hjepa fit --csv my_runs.csv --target success ... --factors P,D,L`: 60 runs of Eq. 15."""
    from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, simulate_runs

    table = simulate_runs(EQ15_EXAMPLE, 60, 200, np.random.default_rng(0))
    with open(live.workdir / "my_runs.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["run", *table])
        writer.writerows([f"run-{i}", *(table[c][i] for c in table)] for i in range(60))


def fitted(keys: set[str]) -> Callable[[Result, Live], None]:
    def check(result: Result, live: Live) -> None:
        out = result.json()
        assert keys <= set(out), sorted(out)
        assert {"alpha_P", "alpha_D", "alpha_L", "epsilon"} <= set(out["params"])
    return check


def fit_csv_keys(result: Result, live: Live) -> None:
    fitted({"params", "effects", "r2", "n_points", "warnings", "convergence"})(result, live)
    assert result.json()["n_points"] == 60


def models(result: Result, live: Live) -> None:
    rows = result.json()
    assert {"nano", "micro"} <= {row["name"] for row in rows}
    assert all({"name", "params", "levels", "input"} <= set(row) for row in rows)


def chinchilla(result: Result, live: Live) -> None:
    assert "(objective huber-log)" in result.out and "alpha_N" in result.out and "alpha_D" in result.out


def bootstrapped_admin(result: Result, live: Live) -> None:
    token = result.out.strip()
    assert re.fullmatch(r"hjp_\S+", token) and "bootstrapped admin 'alice'" in result.err
    me = Client(live.server.url, token).me()
    assert me["name"] == "alice" and me["is_admin"]


def submitted(runs: int | None) -> Callable[[Result, Live], None]:
    """`sweep N: R runs, ...`; the sweep is cancelled again (this module does not run its work)."""
    def check(result: Result, live: Live) -> None:
        found = re.fullmatch(r"sweep (\d+): (\d+) runs, \d+ new jobs, \d+ shared with earlier work\n", result.out)
        assert found, result.out
        live.api.cancel("sweep", int(found.group(1)))
        assert runs is None or int(found.group(2)) == runs
    return check


def watched(result: Result, live: Live) -> None:
    lines = result.out.splitlines()
    assert re.fullmatch(rf"sweep {live.sweep_id} 'readme' by e2e( \(cancelled\))?", lines[0]), lines[0]
    assert re.match(r"runs\s+\[#{30}\]\s+8/8\s+done$", lines[1]), lines[1]
    assert {line.split()[0] for line in lines[2:] if not line.startswith("what a job printed")} == {
        "collect", "train", "evaluate"}


def listed(noun: str, at_least: int) -> Callable[[Result, Live], None]:
    def check(result: Result, live: Live) -> None:
        shown, total = map(int, re.search(rf"^(\d+) of (\d+) {noun}$", result.out, re.M).groups())
        assert shown == total >= at_least, result.out
    return check


def sweeps_listed(result: Result, live: Live) -> None:
    listed("sweeps", 1 + COPIES)(result, live)
    row = next(line for line in result.out.splitlines() if line.split()[0] == str(live.sweep_id))
    assert "readme" in row and "succeeded=8" in row


def job_log(result: Result, live: Live) -> None:
    assert "train" in result.out and "succeeded" in result.out, result.out


def artifacts_listed(result: Result, live: Live) -> None:
    listed("artifacts", 3)(result, live)
    kinds = {line.split()[2] for line in result.out.splitlines()[1:-1]}
    assert {"dataset", "checkpoint", "evaluation"} <= kinds, kinds


def downloaded(result: Result, live: Live) -> None:
    written = [Path(line) for line in result.out.splitlines()]
    out = (live.workdir / DIR).resolve()
    assert written and all(path.is_file() and path.is_relative_to(out) for path in written)
    expected = [f["path"] for f in live.api.artifact_files(int(live.ids["ARTIFACT"]))["items"]]
    assert sorted(str(p.relative_to(out)) for p in written) == sorted(expected)


def runs_over_threshold(result: Result, live: Live) -> None:
    everyone = live.api.runs(sweep_id=live.sweep_id)["items"]
    passing = {r["id"] for r in everyone if r["metrics"]["success_rate"] >= 0.5}
    shown = {int(line.split()[0]) for line in result.out.splitlines()[1:-1]}
    assert shown == passing and result.out.rstrip().endswith(f"{len(passing)} of {len(passing)} runs")


def runs_csv(result: Result, live: Live) -> None:
    rows = list(csv.DictReader(io.StringIO((live.workdir / "runs.csv").read_text())))
    assert list(rows[0]) == ["params", "trajectories", "model.levels", "success_rate"] and len(rows) == 8
    assert {r["model.levels"] for r in rows} == {"1", "2"} and all(r["success_rate"] for r in rows)


def fit_of_runs_csv(result: Result, live: Live) -> None:
    """The README's runs table, fitted by `hjepa fit --csv` as written: one point per run, an exponent per column."""
    out = result.json()
    assert out["n_points"] == 8 and len([name for name in out["params"] if name.startswith("alpha_")]) == 3, out


def no_change(pattern: str) -> Callable[[Result, Live], None]:
    def check(result: Result, live: Live) -> None:
        assert re.fullmatch(pattern, result.out), result.out
        assert live.api.sweep(live.sweep_id)["runs"] == {"succeeded": 8}
    return check


def fit_sweep_json(result: Result, live: Live) -> None:
    fitted({"params", "r2", "n_points", "fit_id", "sweep_id", "run_ids", "selection"})(result, live)
    out = result.json()
    assert out["sweep_id"] == live.sweep_id and len(out["run_ids"]) == 8
    assert out["selection"]["factors"]["fitted"] == ["P", "D", "L"]  # the answer says which factors it took


def fit_across(result: Result, live: Live) -> None:
    first = result.out.splitlines()[0]
    assert re.fullmatch(r"fit \d+ of runs of sweeps 1, 2, 3, task=reach: 24 of 24 runs \(24 succeeded\)", first), first
    assert "alpha_P" in result.out and "MLflow: run" in result.out


def queued_fit(result: Result, live: Live) -> None:
    found = re.fullmatch(r"fit (\d+) (queued|running|succeeded), factors [\w,]+: GET (\S*/fits/\d+) until it "
                         r"succeeded; `hjepa fits` lists it then\n", result.out)
    assert found, result.out
    done = live.api.wait_for_fit(int(found.group(1)), timeout_s=240)  # so that `hjepa fits` lists it
    assert done["status"] == "succeeded" and done["request"]["config"]["n_bootstrap"] == 10000


def await_queued_fit(live: Live) -> None:
    """The --no-wait line's fit, done: `hjepa fits` lists succeeded fits only (the README's tour shows
    `hjepa fits` before docs/service.md's --no-wait line, so this may run before that line's check)."""
    queued = re.match(r"fit (\d+) ", live.results[NO_WAIT].out)
    assert queued, live.results[NO_WAIT].out
    assert live.api.wait_for_fit(int(queued.group(1)), timeout_s=240)["status"] == "succeeded"


def fits_listed(result: Result, live: Live) -> None:
    listed("fits", 3)(result, live)  # `hjepa fit 1 --json` is FIT_SWEEP's fit again: returned, not stored twice
    rows = [line.split() for line in result.out.splitlines()[1:-1]]
    assert [row[1] for row in rows] == [str(live.sweep_id), "1,2,3", str(live.sweep_id)]  # newest first
    assert all(re.search(r"alpha_D( unidentified|=)", line) for line in result.out.splitlines()[1:-1])


def suggested(result: Result, live: Live) -> None:
    assert result.out.startswith(f"sweep {live.sweep_id}, fit ")
    written = re.findall(r"^wrote (\S+)  \(hjepa submit \1\)$", result.out, re.M)
    assert written and written[0] == f"{DIR}/suggested-1.yaml", result.out
    assert all((live.workdir / path).is_file() for path in written)


def reported(result: Result, live: Live) -> None:
    out = (live.workdir / DIR).resolve()
    assert f"{out / 'report.html'}\n" in result.out and f"{out / 'report.md'}\n" in result.out
    assert re.search(r"\d+ image\(s\) under .*; report key \w+; MLflow: ", result.out), result.out
    assert (out / "report.html").read_text().lstrip().lower().startswith("<!doctype html")


def dry_run(result: Result, live: Live) -> None:
    assert result.out.startswith("study paper at scale cpu (tag paper-cpu): ")
    assert re.search(r"^distinct jobs \(shared work counted once\): \d+ collect, \d+ train, \d+ evaluate$",
                     result.out, re.M)


def study_submitted(result: Result, live: Live) -> None:
    ids = [int(i) for i in re.findall(r"^sweep (\d+) ", result.out, re.M)]
    for sweep_id in ids:  # do not run the study here: 218 (cpu) or 250 (paper) runs
        live.api.cancel("sweep", sweep_id)
    assert ids and f"then: hjepa report {' '.join(map(str, ids))} --out paper-report" in result.out


def status_with_job_ids(result: Result, live: Live) -> None:
    lines = result.out.splitlines()
    assert re.fullmatch(rf"sweep {live.sweep_id} 'readme' by e2e", lines[0]), lines[0]
    stages = {line.split()[0]: line for line in lines if line.split()[0] in {"collect", "train", "evaluate"}}
    assert set(stages) == {"collect", "train", "evaluate"}, result.out
    train_jobs = {job["id"] for run in live.api.runs(sweep_id=live.sweep_id)["items"]
                  for job in live.api.run(run["id"])["jobs"] if job["stage"] == "train"}
    shown = re.search(r"jobs ([\d, -]+)$", stages["train"])
    assert shown, stages["train"]
    assert expand_ranges(shown.group(1)) == train_jobs and "what a job printed: hjepa logs JOB" in result.out


def expand_ranges(text: str) -> set[int]:
    """`2-5, 9` -> {2, 3, 4, 5, 9}."""
    ids = set()
    for part in text.split(","):
        first, _, last = part.strip().partition("-")
        ids.update(range(int(first), int(last or first) + 1))
    return ids


def table_rows(result: Result) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of a `hjepa runs` table: its header, then every line up to `N of M runs`."""
    lines = [line for line in result.out.splitlines() if line.strip()]
    return lines[0].split(), [line.split() for line in lines[1:-1]]


def runs_sorted(result: Result, live: Live) -> None:
    header, rows = table_rows(result)
    assert header[:2] == ["id", "sweep_id"] and {"seed", "status", "success_rate"} <= set(header), header
    assert {"model.levels", "data.fraction"} <= set(header)  # the grid
    success = [float(row[header.index("success_rate")]) for row in rows]
    assert len(rows) == 8 and success == sorted(success, reverse=True), success


def runs_cells(result: Result, live: Live) -> None:
    header, rows = table_rows(result)  # one seed per cell in the seed sweep: each cell once, no σ to show
    assert "seeds" in header and len(rows) == 8 and result.out.rstrip().endswith("8 of 8 runs in 8 cells"), result.out


def runs_any_columns(result: Result, live: Live) -> None:
    header, rows = table_rows(result)
    assert header == ["model.preset", "data.fraction", "seed", "success_rate", "train_cpu_s"], header
    assert len(rows) == 8 and {row[0] for row in rows} == {"nano"}  # a spec field outside the grid
    assert all(float(row[4]) > 0 for row in rows)  # what each run's train job measured


def fit_of_sweep_1(result: Result, live: Live) -> None:
    fit_sweep_json(result, live)
    out = result.json()
    assert out["fit_id"] == run_line(live, FIT_SWEEP).json()["fit_id"]  # the same fit, returned again


def collected(result: Result, live: Live) -> None:
    assert (live.workdir / "data" / "reach" / "manifest.json").is_file(), result.out


def trained(result: Result, live: Live) -> None:
    assert (live.workdir / "runs" / "reach" / "final.pt").is_file()
    json.loads(result.out.strip().splitlines()[-1])


def evaluated(result: Result, live: Live) -> None:
    summary = result.json()
    assert "success_rate_mean" in summary and summary["split"] == "evaluation"
    assert len(re.findall(r"^seed \d: success", result.out, re.M)) == 5


def validated(result: Result, live: Live) -> None:
    summary = result.json()
    assert summary["split"] == "validation" and summary["seeds"] == [1] and summary["episodes_per_seed"] == 40


@dataclass(frozen=True)
class Case:
    check: Callable[[Result, Live], None]
    slow: bool = False
    service: bool = True  # needs the seeded sweep (else it runs while the seed trains)
    after: tuple[str, ...] = ()  # README lines whose output this one reads: run first
    setup: Callable[[Live], None] | None = None
    without_token: bool = False


SERVE = "hjepa serve"  # the module's service itself (test_hjepa_serve_answers)
FIT_SWEEP = "hjepa fit SWEEP --json"
RUNS_CSV = "hjepa runs --sweep SWEEP --csv --columns params,trajectories,model.levels,success_rate > runs.csv"
SUGGEST = "hjepa suggest SWEEP --n 3 --out DIR"
NO_WAIT = "hjepa fit SWEEP --bootstrap 10000 --no-wait"
CASES: dict[str, Case] = {
    # the README's tour (the demo's sweeps 1-3; here the seed sweep and its copies)
    "hjepa status 1": Case(status_with_job_ids),
    "hjepa runs --sweep 1 --sort=-success_rate": Case(runs_sorted),
    "hjepa runs --sweep 1 --cells": Case(runs_cells),
    "hjepa runs --sweep 1 --columns model.preset,data.fraction,seed,success_rate,train_cpu_s": Case(runs_any_columns),
    "hjepa fit 1 --json": Case(fit_of_sweep_1, after=(FIT_SWEEP,)),
    "hjepa suggest 1 --n 3 --out DIR": Case(suggested, after=(FIT_SWEEP,)),
    "hjepa report 1 2 3 --out DIR": Case(reported, after=("hjepa fit 1 2 3 --spec task=reach",)),
    # the docs pages'
    "hjepa collect --task reach --out data/reach": Case(collected, slow=True, service=False),
    "hjepa models --json": Case(models, service=False),
    "hjepa train --dataset data/reach --out runs/reach": Case(
        trained, slow=True, service=False, after=("hjepa collect --task reach --out data/reach",)),
    "hjepa evaluate --checkpoint runs/reach/final.pt --planner hierarchical --seeds 0 1 2 3 4": Case(
        evaluated, slow=True, service=False, after=("hjepa train --dataset data/reach --out runs/reach",)),
    "hjepa evaluate --checkpoint runs/reach/final.pt --split validation --seeds 1 --episodes 40": Case(
        validated, slow=True, service=False, after=("hjepa train --dataset data/reach --out runs/reach",)),
    "hjepa evaluate --planner mpc --task push --episodes 20 --seeds 0 1 2 3 4": Case(
        evaluated, slow=True, service=False),
    "hjepa fit --csv my_runs.csv --target success --transform 1-x --factors P,D,L --json": Case(
        fit_csv_keys, service=False, setup=write_simulated_runs),
    "hjepa fit --csv tests/data/chinchilla_approach3.csv --target loss --factors N,D --objective huber-log": Case(
        chinchilla, service=False),
    "hjepa token create --admin alice": Case(bootstrapped_admin, service=False, without_token=True),
    "hjepa submit examples/demo_sweep.yaml": Case(submitted(18)),
    "hjepa status SWEEP --watch": Case(watched),
    "hjepa sweeps": Case(sweeps_listed),
    "hjepa logs JOB": Case(job_log),
    "hjepa artifacts RUN": Case(artifacts_listed),
    "hjepa artifacts --download ARTIFACT --out DIR": Case(downloaded),
    "hjepa runs --sweep SWEEP --metric 'success_rate>=0.5'": Case(runs_over_threshold),
    RUNS_CSV: Case(runs_csv),
    "hjepa fit --csv runs.csv --target success_rate --transform 1-x --factors params,trajectories,model.levels --json":
        Case(fit_of_runs_csv, after=(RUNS_CSV,)),
    "hjepa cancel sweep SWEEP": Case(no_change(r"sweep 1 has finished \(every run of it has ended\): nothing to "
                                               r"cancel, nothing changed\n")),
    "hjepa retry sweep SWEEP": Case(no_change(r"re-queued 0 jobs of 0 runs\n")),
    FIT_SWEEP: Case(fit_sweep_json),
    "hjepa fit 1 2 3 --spec task=reach": Case(fit_across),
    NO_WAIT: Case(queued_fit),
    "hjepa fits": Case(fits_listed, after=(FIT_SWEEP, "hjepa fit 1 --json", "hjepa fit 1 2 3 --spec task=reach", NO_WAIT),
                       setup=await_queued_fit),
    SUGGEST: Case(suggested, after=(FIT_SWEEP,)),
    "hjepa submit DIR/suggested-1.yaml": Case(submitted(None), after=(SUGGEST,)),
    "hjepa report SWEEP --out DIR": Case(reported, after=(FIT_SWEEP,)),
    "hjepa report 3 4 5 6 7 --out DIR": Case(reported),
    "hjepa report SWEEP --out DIR --no-mlflow": Case(reported),
    "hjepa study paper --scale cpu --dry-run": Case(dry_run, service=False),
    "hjepa study paper --scale cpu": Case(study_submitted, slow=True),
    "hjepa report 1 2 3 4 5 6 7 --out DIR": Case(reported),
    "hjepa study paper --scale paper": Case(study_submitted, slow=True),
}


def test_every_readme_line_is_classified():
    lines = set(readme_commands())
    unclassified = sorted(lines - set(CASES) - {SERVE})
    assert not unclassified, f"README or docs lines this module does not run yet: add each to CASES: {unclassified}"
    gone = sorted(set(CASES) - lines)
    assert not gone, f"CASES lines neither the README nor docs/ show any more: drop or update them: {gone}"
    assert SERVE in lines


def test_hjepa_serve_answers(live):
    """`hjepa serve` as the README writes it, on a free port: the service every other line talks to."""
    words = shlex.split(SERVE)
    assert live.server.proc.args[1:] == [*words[1:], "--port", str(live.server.port), "--log-level", "warning"]
    assert httpx.get(f"{live.server.url}/health", timeout=10).status_code == 200
    assert httpx.get(f"{live.server.url}/ready", timeout=10).status_code == 200


def _params() -> list:
    params = []
    for line in dict.fromkeys(readme_commands()):  # a line shown twice runs once
        case = CASES.get(line)
        if case is not None:
            params.append(pytest.param(line, marks=[pytest.mark.slow] if case.slow else [], id=line))
    return params


@pytest.mark.parametrize("line", _params())
def test_a_readme_command_runs_as_written(line, request):
    live = request.getfixturevalue("seeded" if CASES[line].service else "live")
    result = run_line(live, line)
    CASES[line].check(result, live)
