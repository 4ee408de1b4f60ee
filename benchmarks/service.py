"""The service's overhead over plain Ray: a sweep of short jobs through API, queue, scheduler and Ray.

`service_s`: from POST /sweeps until every run is final, with the embedded service (SQLite, local
MLflow store, the scheduler beside a uvicorn API on a free port) already running. `plain_ray_s`:
the same stage functions (`workers.tasks`) with the same payloads as plain Ray tasks on the same
local Ray, in dependency order, writing to a separate artifact folder and without MLflow (what a
researcher would otherwise script by hand). Each path is timed warm, after a small warm-up sweep
of its own: Ray's worker processes have imported the stage code and opened the MLflow store
(one-time costs of a long-running service, a few seconds per worker on first use).
`ratio` = service_s / plain_ray_s (target <= 1.2).

A third path separates the cost of the service's machinery (API, queue, scheduler) from the cost
of tracking every run in MLflow: `plain_ray_tracked_s` is plain Ray again, with the MLflow
tracking a careful script would do by hand (`ByHandTracking`: the same runs, params, tags,
config.json, metrics and ends, through the same `workers.tracking` calls, into a SQLite store of
its own). `ratio_vs_tracked` = service_s / plain_ray_tracked_s.

The machine is shared and noisy, so the three paths take turns for `--rounds` rounds (seeds of
their own each round, so the service never reuses an earlier round's work, which it checks; the
order rotates from round to round) and the JSON gives the medians (`ratio`: the median of the
rounds' ratios) with every round's figures beside them. `driver_cpu_s` is this process's CPU
during each path; `service_cpu_s_by_thread` splits the service's by thread (MLflow tracking,
scheduler, API, the benchmark's own polling, Ray's driver threads): on two busy cores that CPU is
taken from the jobs.
`worker_cpu_s` is the CPU of Ray's worker processes during each path: the same stages, so the
difference is the workers' MLflow logging plus what the machine made the same work cost that round
(on a shared VM, identical rounds differ by a few core-seconds).

The sweep: `--learned` tiny learned chains (collect over 2 shards -> train -> evaluate, Reach,
nano preset, 16x16 pixels; one chain per data seed) and `--baselines` evaluations of the manual
MPC baseline (one per run seed): 3 x 10 + 25 = 55 jobs by default.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

from service.embedded import API_THREAD


# One learned chain: real stages, a few seconds of work in all on one core.
LEARNED_BASE: dict[str, Any] = {
    "task": "reach",
    "data": {"trajectories": 8, "shard_size": 4, "episode_steps": 24, "image_size": 16, "obs_mode": "pixels"},
    "model": {"preset": "nano"},
    "train": {"steps": 20, "batch_size": 16, "log_every": 5, "checkpoint_every": 10, "device": "cpu"},
    "planner": {"kind": "flat", "device": "cpu"},
    "evaluation": {"episodes": 3, "media_episodes": 0, "diversity_goals": 0, "prediction_windows": 0},
}
# One baseline evaluation: the manual MPC on Reach (no data, no model).
BASELINE_BASE: dict[str, Any] = {
    "task": "reach",
    "data": {"episode_steps": 40, "image_size": 16, "obs_mode": "state"},
    "planner": {"kind": "mpc"},
    "evaluation": {"episodes": 3, "media_episodes": 0, "diversity_goals": 0, "prediction_windows": 0},
}
ONE_CORE = {"num_cpus": 1, "memory_mb": 512}
RESOURCES = {"collect": ONE_CORE, "train": ONE_CORE, "evaluate": ONE_CORE}
PATHS = ("plain_ray", "plain_ray_tracked", "service")  # the three ways the benchmark runs each round's sweeps
POLL_S = 0.1  # how often the benchmark looks whether the sweep is done (its delay counts in service_s)
TIMEOUT_S = 1800.0
BENCH_MEMBER = "bench"  # the member the benchmark submits as, on its own data dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--learned", type=int, default=10, help="learned chains (3 jobs each)")
    parser.add_argument("--baselines", type=int, default=25, help="MPC baseline evaluations (1 job each)")
    parser.add_argument("--cpus", type=int, default=None, help="local Ray CPUs (default: all)")
    parser.add_argument("--rounds", type=int, default=6, help="rounds of the three paths (a multiple of 3 runs "
                                                               "each of their orders equally often)")
    parser.add_argument("--data-dir", type=Path, default=None, help="keep the service's data here (default: a "
                                                                    "temporary folder)")


def sweeps(learned: int, baselines: int, seeds: SeedBlocks) -> list[dict[str, Any]]:
    """The benchmark's SweepSpecs (as dicts), on seeds of their own from `seeds`: no job matches a
    job of another sweep of the benchmark, which the service would reuse rather than run."""
    out = []
    if learned:
        data_seeds = seeds.take("data", learned)
        base = {**LEARNED_BASE, "resources": RESOURCES}
        out.append({"name": f"bench-learned-d{data_seeds[0]}", "base": base,
                    "grid": {"data.data_seed": data_seeds}, "seeds": [0]})
    if baselines:
        run_seeds = seeds.take("run", baselines)
        base = {**BASELINE_BASE, "resources": RESOURCES}
        out.append({"name": f"bench-mpc-s{run_seeds[0]}", "base": base, "grid": {}, "seeds": run_seeds})
    return out


class SeedBlocks:
    """Disjoint blocks of consecutive seeds, handed out upwards from a random start (in the lower
    half of each seed space, so benchmarks that share a `--data-dir` rarely meet). Drawing each
    sweep's block at random instead let blocks overlap now and then (only 2147 data seeds): the
    service then reused the overlap's jobs, and its round timed less work than plain Ray's."""

    def __init__(self, rng: random.Random):
        from hjepa_core.configs.seeds import MAX_DATA_SEED, MAX_RUN_SEED

        self.limits = {"data": MAX_DATA_SEED, "run": MAX_RUN_SEED}
        self.next = {space: rng.randrange((limit + 1) // 2) for space, limit in self.limits.items()}

    def take(self, space: str, n: int) -> list[int]:
        start = self.next[space]
        if start + n > self.limits[space] + 1:
            raise ValueError(f"out of {space} seeds: {n} more from {start}, at most {self.limits[space]}")
        self.next[space] = start + n
        return list(range(start, start + n))


def stage_plan(specs: list[dict[str, Any]]) -> list[Any]:
    """Every distinct StageSpec of the sweeps (dependencies first), as the service plans them."""
    from hjepa_core.configs.sweep import SweepSpec
    from service.sweeps import plan_sweep

    seen: dict[str, Any] = {}
    for spec in specs:
        for run in plan_sweep(SweepSpec.model_validate(spec)).runs:
            for stage in run.stages:
                seen.setdefault(stage.key, stage)
    return list(seen.values())


class ByHandTracking:
    """The MLflow tracking a researcher's own Ray script would do for the same sweeps, through the
    same `workers.tracking` calls as the service: each run created (experiment per sweep, every spec
    field as a param, tags, config.json) just before the first stage that logs to it is submitted,
    the stages given their `TrackingTarget`, and the run ended once its last stage finished. All of
    it in the script's own loop, as a script would (the service does its share in a thread)."""

    def __init__(self, specs: list[dict[str, Any]], tracking_uri: str, label: str):
        from hjepa_core.configs.sweep import SweepSpec
        from service.jobs.run_tracking import run_name
        from service.sweeps import plan_sweep
        from workers.tracking import SweepExperiment

        self.tracking_uri = tracking_uri
        self._runs: dict[str, dict[str, Any]] = {}  # run key -> start_tracked_run's arguments
        self._serves: dict[str, list[str]] = {}  # stage key -> the run keys it serves
        self._stages_left: dict[str, set[str]] = {}  # run key -> its stages not finished yet
        self._mlflow_ids: dict[str, str] = {}
        self._experiment_ids: dict[str, str] = {}  # sweep label -> the experiment made for it
        for spec in specs:
            sweep = SweepSpec.model_validate(spec)
            for i, run in enumerate(plan_sweep(sweep).runs):
                key = f"{label}/{sweep.name}/{i}"
                self._runs[key] = {
                    "sweep_id": f"{label}-{sweep.name}", "run_key": key, "spec": {**run.spec, "seed": run.seed},
                    "tags": {"owner": "plain-ray", "spec_hash": run.spec_hash, "seed": run.seed},
                    "run_name": run_name(run.spec, run.params, run.seed),
                    # the experiment's description, kind and grid view, as the service sets them
                    "experiment": SweepExperiment.of_sweep(f"{label}-{sweep.name}", spec, owner="plain-ray",
                                                           runs=sweep.size)}
                self._stages_left[key] = {stage.key for stage in run.stages}
                for stage in run.stages:
                    self._serves.setdefault(stage.key, []).append(key)

    def target(self, stage_key: str) -> dict[str, Any]:
        """The stage's TrackingTarget (as a dict), creating the MLflow runs it serves on first use."""
        from workers.tracking import client_for, create_sweep_experiment, start_tracked_run

        for key in self._serves[stage_key]:
            if key not in self._mlflow_ids:
                arguments = dict(self._runs[key])
                description, sweep = arguments.pop("experiment"), arguments["sweep_id"]
                if sweep not in self._experiment_ids:  # made once, as the service makes a sweep's
                    self._experiment_ids[sweep] = create_sweep_experiment(client_for(self.tracking_uri), sweep,
                                                                          description)[0]
                self._mlflow_ids[key] = start_tracked_run(self.tracking_uri, self._experiment_ids[sweep], **arguments)
        return {"tracking_uri": self.tracking_uri, "run_ids": [self._mlflow_ids[k] for k in self._serves[stage_key]]}

    def finished(self, stage_key: str) -> None:
        """End the MLflow runs whose last stage this was."""
        from workers.tracking import finish_run

        for key in self._serves[stage_key]:
            self._stages_left[key].discard(stage_key)
            if not self._stages_left[key]:
                finish_run(self.tracking_uri, self._mlflow_ids[key], succeeded=True)

    @property
    def mlflow_run_ids(self) -> dict[str, str]:
        return dict(self._mlflow_ids)


def plain_ray(stages: list[Any], store_uri: str, tracking: ByHandTracking | None = None) -> float:
    """Run the stages as plain Ray tasks, each as soon as its upstream finished, tracked in MLflow
    by `tracking` (None: not at all); returns seconds."""
    import ray

    from workers.tasks import (
        ray_options,
        run_collect_shard,
        run_evaluate,
        run_finalize_collect,
        run_train,
        shard_count,
    )

    by_key = {s.key: s for s in stages}
    done: set[str] = set()
    pending: dict[Any, tuple[str, str]] = {}  # ref -> (stage key, phase)
    shards_left: dict[str, int] = {}
    started: set[str] = set()

    def target(key: str) -> dict[str, Any] | None:
        return tracking.target(key) if tracking is not None else None

    def submit_ready() -> None:
        for stage in stages:
            if stage.key in started or not all(d in done for d in stage.depends_on):
                continue
            started.add(stage.key)
            options = ray_options(stage.resources.model_dump())
            if stage.stage == "collect":  # the shards log nothing: their runs are created for the finalize
                shards_left[stage.key] = shard_count(stage.payload)
                for shard in range(shards_left[stage.key]):
                    ref = run_collect_shard.options(**options).remote(stage.payload, stage.key, shard, store_uri)
                    pending[ref] = (stage.key, "shard")
            elif stage.stage == "train":
                ref = run_train.options(**options).remote(stage.payload, stage.key, stage.depends_on[0], store_uri,
                                                          target(stage.key))
                pending[ref] = (stage.key, "final")
            else:
                upstream = stage.depends_on[0] if stage.depends_on else None
                ref = run_evaluate.options(**options).remote(stage.payload, stage.key, upstream, store_uri,
                                                             target(stage.key))
                pending[ref] = (stage.key, "final")

    start = time.perf_counter()
    submit_ready()
    while pending:
        [ref], _ = ray.wait(list(pending), num_returns=1)
        key, phase = pending.pop(ref)
        ray.get(ref)
        stage = by_key[key]
        if phase == "shard":
            shards_left[key] -= 1
            if shards_left[key] == 0:
                ref = run_finalize_collect.options(**ray_options(stage.resources.model_dump())).remote(
                    stage.payload, key, store_uri, target(key))
                pending[ref] = (key, "final")
            continue
        done.add(key)
        submit_ready()
        if tracking is not None:
            tracking.finished(key)
    return time.perf_counter() - start


class ServiceRound(NamedTuple):
    seconds: float  # from the first POST until every run is final
    statuses: dict[str, int]  # of the round's jobs
    driver_cpu_s: float  # this process (API, scheduler, MLflow bookkeeping) meanwhile
    by_thread: dict[str, float]  # the same, by thread group
    worker_cpu_s: float  # Ray's worker processes meanwhile


def through_service(specs: list[dict[str, Any]], warm_up_specs: list[dict[str, Any]], data_dir: Path) -> ServiceRound:
    """Start the embedded service, run the warm-up sweeps through it, then submit `specs` over HTTP
    and time them (see ServiceRound)."""
    from service.api.main import create_app
    from service.client import Client
    from service.db import Database, upgrade
    from service.embedded import member_token, serve_in_thread
    from service.jobs.scheduler import Scheduler
    from service.settings import Settings
    from service.sweep_progress import job_statuses

    settings = Settings(data_dir=data_dir)
    upgrade(settings.database_url)
    db = Database(settings.database_url)
    url, stop = serve_in_thread(create_app(settings, services=[Scheduler(settings=settings)], db=db))
    try:
        client = Client(url, member_token(db, BENCH_MEMBER, label="service benchmark"))
        submit_and_wait(client, db, warm_up_specs)
        cpu, threads, workers = resource.getrusage(resource.RUSAGE_SELF), thread_cpu(), process_cpu()
        start = time.perf_counter()
        sweep_ids, reused = submit_and_wait(client, db, specs)
        elapsed = time.perf_counter() - start
        if reused:
            raise RuntimeError(f"the timed sweeps reused {reused} jobs already done in {data_dir}: the round "
                               "would time less work than plain Ray's (use a fresh --data-dir)")
        driver_cpu, by_thread, worker_cpu = _cpu_since(cpu), thread_cpu_since(threads), process_cpu_since(workers)
        statuses = job_statuses(db, sweep_ids)
        if set(statuses) != {"succeeded"}:
            raise RuntimeError(f"benchmark jobs did not all succeed: {statuses}")
        return ServiceRound(elapsed, statuses, driver_cpu, by_thread, worker_cpu)
    finally:
        stop()
        db.dispose()


def submit_and_wait(client: Any, db: Any, specs: list[dict[str, Any]]) -> tuple[list[int], int]:
    """POST the sweeps and wait until all their runs are final; returns the sweep ids and how many
    of their jobs the service reused from earlier sweeps instead of running them."""
    from service.sweep_progress import runs_live

    created = [client.submit_sweep(json.dumps(spec), "json") for spec in specs]
    sweep_ids = [c["sweep_id"] for c in created]
    deadline = time.monotonic() + TIMEOUT_S
    while runs_live(db, sweep_ids):
        if time.monotonic() > deadline:
            raise TimeoutError(f"the benchmark sweeps did not finish in {TIMEOUT_S:.0f} s")
        time.sleep(POLL_S)
    return sweep_ids, sum(c["jobs_reused"] for c in created)


# Where the service process's CPU goes, by thread name (prefix match, first wins); "ray_driver" is
# the rest: Ray's own C++ threads in the driver, which plain Ray has too.
THREAD_GROUPS = (("mlflow_tracking", ("hjepa-tracking",)), ("scheduler", ("hjepa-scheduler", "hjepa-lease-keeper")),
                 ("api", (API_THREAD, "AnyIO worker thread")), ("benchmark", ("MainThread",)))
RAY_WORKER_PREFIX = "ray::"  # the names Ray gives its worker processes


def _stat(path: str) -> tuple[str, float] | None:
    """(name, CPU seconds: utime + stime) of a process or thread from its /proc stat file; None if
    it ended meanwhile. The name sits in parentheses and may hold spaces or parentheses itself."""
    try:
        stat = Path(path).read_text()
    except OSError:
        return None
    name, rest = stat[stat.index("(") + 1:].rsplit(")", 1)
    fields = rest.split()
    return name, (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu() -> dict[int, tuple[str, float]]:
    """CPU seconds of each live thread of this process: {native id: (group, seconds)} (Linux's
    /proc; empty elsewhere)."""
    names = {thread.native_id: thread.name for thread in threading.enumerate()}  # Python's, not the kernel's
    out = {}
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else []:
        if (stat := _stat(f"/proc/self/task/{tid}/stat")) is None:
            continue
        name = names.get(int(tid), "")
        group = next((g for g, prefixes in THREAD_GROUPS if name.startswith(prefixes)), "ray_driver")
        out[int(tid)] = (group, stat[1])
    return out


def thread_cpu_since(before: dict[int, tuple[str, float]]) -> dict[str, float]:
    by_group: dict[str, float] = {}
    for tid, (group, seconds) in thread_cpu().items():
        by_group[group] = by_group.get(group, 0.0) + seconds - before.get(tid, (group, 0.0))[1]
    return by_group


def process_cpu(prefix: str = RAY_WORKER_PREFIX) -> dict[int, float]:
    """CPU seconds of each process whose name starts with `prefix` (Ray names its worker
    processes `ray::...`): {pid: seconds} (Linux's /proc; empty elsewhere)."""
    out = {}
    for pid in filter(str.isdigit, os.listdir("/proc") if os.path.isdir("/proc/self") else []):
        if (stat := _stat(f"/proc/{pid}/stat")) is not None and stat[0].startswith(prefix):
            out[int(pid)] = stat[1]
    return out


def process_cpu_since(before: dict[int, float], prefix: str = RAY_WORKER_PREFIX) -> float:
    return sum(seconds - before.get(pid, 0.0) for pid, seconds in process_cpu(prefix).items())


def _cpu_since(before: resource.struct_rusage) -> float:
    now = resource.getrusage(resource.RUSAGE_SELF)
    return (now.ru_utime - before.ru_utime) + (now.ru_stime - before.ru_stime)


def warm_up_sweeps(cpus: int, seeds: SeedBlocks) -> list[dict[str, Any]]:
    """A chain and a baseline per CPU: every Ray worker imports the stage code (and, through the
    service, opens its MLflow store) before the timed part."""
    return sweeps(learned=cpus, baselines=cpus, seeds=seeds)


def run(args: argparse.Namespace) -> dict:
    import ray

    from workers.ray_runtime import init_ray, shutdown_ray

    if args.rounds < 1:
        raise ValueError(f"--rounds must be at least 1, got {args.rounds}")
    seeds = SeedBlocks(random.Random())
    rounds = [sweeps(args.learned, args.baselines, seeds) for _ in range(args.rounds)]
    seconds: dict[str, list[float]] = {path: [] for path in PATHS}
    driver_cpu: dict[str, list[float]] = {path: [] for path in PATHS}
    worker_cpu: dict[str, list[float]] = {path: [] for path in PATHS}
    service_threads: list[dict[str, float]] = []
    statuses: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="hjepa-bench-service-") as tmp:
        data_dir = args.data_dir or Path(tmp) / "service"
        by_hand_store = f"sqlite:///{Path(tmp) / 'plain-mlflow' / 'mlflow.db'}"
        init_ray(num_cpus=args.cpus, log_to_driver=False)
        try:
            cpus = int(ray.cluster_resources().get("CPU", 1))
            warm_up = warm_up_sweeps(cpus, seeds)  # the workers also open the by-hand MLflow store
            plain_ray(stage_plan(warm_up), (Path(tmp) / "warm-up").as_uri(),
                      ByHandTracking(warm_up, by_hand_store, "warm-up"))
            for i, specs in enumerate(rounds):
                def run_plain(tracked: bool) -> None:
                    path = "plain_ray_tracked" if tracked else "plain_ray"
                    tracking = ByHandTracking(specs, by_hand_store, f"round-{i}") if tracked else None
                    cpu, workers = resource.getrusage(resource.RUSAGE_SELF), process_cpu()
                    seconds[path].append(plain_ray(stage_plan(specs), (Path(tmp) / f"{path}-{i}").as_uri(), tracking))
                    driver_cpu[path].append(_cpu_since(cpu))
                    worker_cpu[path].append(process_cpu_since(workers))

                def run_service() -> None:
                    measured = through_service(specs, warm_up_sweeps(cpus, seeds) if i == 0 else [], data_dir)
                    seconds["service"].append(measured.seconds)
                    driver_cpu["service"].append(measured.driver_cpu_s)
                    worker_cpu["service"].append(measured.worker_cpu_s)
                    service_threads.append(measured.by_thread)
                    for status, count in measured.statuses.items():
                        statuses[status] = statuses.get(status, 0) + count

                # The order of the three paths rotates from round to round: none always runs right
                # after another (a drifting machine or leftovers would bias it).
                steps = [lambda: run_plain(tracked=False), lambda: run_plain(tracked=True), run_service]
                for step in steps[i % 3:] + steps[:i % 3]:
                    step()
        finally:
            shutdown_ray()
    stages = stage_plan(rounds[0])
    counts: dict[str, int] = {}
    for stage in stages:
        counts[stage.stage] = counts.get(stage.stage, 0) + 1
    service, plain, tracked = seconds["service"], seconds["plain_ray"], seconds["plain_ray_tracked"]
    ratios = [s / p for s, p in zip(service, plain, strict=True)]
    ratios_tracked = [s / p for s, p in zip(service, tracked, strict=True)]
    service_s, plain_s = statistics.median(service), statistics.median(plain)

    def medians(values: dict[str, list[float]]) -> dict[str, float]:
        return {path: round(statistics.median(values[path]), 2) for path in PATHS}

    return {
        "jobs": len(stages),
        "jobs_by_stage": counts,
        "runs": args.learned + args.baselines,
        "ray_cpus": cpus,
        "rounds": args.rounds,
        "service_s": round(service_s, 2),
        "plain_ray_s": round(plain_s, 2),
        "ratio": round(statistics.median(ratios), 3),
        "ratios": [round(r, 3) for r in ratios],
        "plain_ray_tracked_s": round(statistics.median(tracked), 2),
        "ratio_vs_tracked": round(statistics.median(ratios_tracked), 3),
        "ratios_vs_tracked": [round(r, 3) for r in ratios_tracked],
        **{f"{path}_s_rounds": [round(x, 2) for x in seconds[path]] for path in PATHS},
        "overhead_per_job_s": round((service_s - plain_s) / len(stages), 3),
        "driver_cpu_s": medians(driver_cpu),
        "worker_cpu_s": medians(worker_cpu),
        "worker_cpu_s_rounds": {path: [round(x, 2) for x in worker_cpu[path]] for path in PATHS},
        "service_cpu_s_by_thread": {group: round(statistics.median(r.get(group, 0.0) for r in service_threads), 2)
                                    for group in sorted({g for r in service_threads for g in r})},
        "service_mlflow": "embedded SQLite store (every run tracked)",
        "plain_ray_mlflow": "none",
        "plain_ray_tracked_mlflow": "embedded SQLite store: the same runs, created, logged and ended by the script",
        "job_statuses": statuses,
    }
