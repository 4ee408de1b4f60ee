"""Ray tasks around the hjepa_core stage functions: collect -> dataset, train -> checkpoint,
evaluate -> metrics.

Each task takes the stage's payload (the JSON of its spec, `StageSpec.payload`), the job's key,
the artifact store's URI and, optionally, where to log in MLflow (`TrackingTarget` as a dict), and
returns a small JSON-able result: `metrics` ({name: number}, stored in SQL for every run of the
job), `step`, `compute` (what the stage cost: wall_s, cpu_s, gpu_s, `hjepa_core.compute`; stored in
its job's columns), `artifacts` (records of what was written: name, kind, uri, `sha256:` checksum,
size) and `details`. No service object crosses into or out of a task. The caller picks resources:

    run_train.options(**ray_options(job.resources)).remote(payload, key, dataset_key, store_uri, tracking)

Outputs live in the artifact store under `{kind}/{job key}` (kind: dataset, checkpoint,
evaluation), published atomically. Every task is idempotent: a task that finds its output complete
returns the same result without redoing the work (at-least-once delivery is safe), collection
shards already written are kept, and a retried training job resumes from the latest checkpoint in
its staging directory. Each task body is also a plain function (`*_stage`) that runs without Ray.

Ray retries a task once by itself when its worker process dies (`max_retries=1`); every other
failure returns to the caller, whose queue decides about retrying.

Compute accounting: each stage measures itself. A collection's is the sum of its shard tasks'
(each writes `compute-shard-NNNNN.json` beside its shard, kept in the dataset) and its finalize
task's; a training's is what its final checkpoint recorded (the trainer's count, over resumed
attempts, with the FLOPs, which join its metrics: `flops_per_step`, `flops_total`); an
evaluation's is measured around `evaluate` (GPU-seconds when a learned planner ran on CUDA). Each
stage logs them to MLflow once, as `compute/STAGE_wall_s` etc. (`workers.metric_names`). A
delivery that finds the output published returns the first one's figures.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from numbers import Real
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # workers render headless; set before MuJoCo is imported

import ray  # noqa: E402

from hjepa_core.compute import FIELDS as COMPUTE_FIELDS  # noqa: E402
from hjepa_core.compute import FLOPS_PER_STEP, FLOPS_TOTAL, Compute, ComputeMeter  # noqa: E402
from hjepa_core.logging import MetricLogger, NullLogger  # noqa: E402
from workers.artifacts import ArtifactStore, artifact_key, open_store  # noqa: E402
from workers.metric_logger import MlflowMetricLogger  # noqa: E402
from workers.metric_names import compute_name, tracked_name  # noqa: E402
from workers.stage_output import OUTPUT_ATTRIBUTE, RESULT_KEY, PrintingLogger, captured_output  # noqa: E402
from workers.tracking import TrackingTarget  # noqa: E402

DATASET, CHECKPOINT, EVALUATION = "dataset", "checkpoint", "evaluation"  # artifact kinds
TRACKED = "tracked"  # marks (`ArtifactStore.mark`) of jobs whose stage has started logging to MLflow,
# removed once the stage's output is published (an execution after that returns it and logs nothing)
RESULT_FILE = "result.json"  # the task's result, stored inside its artifact: a retry returns it as is
FINAL_CHECKPOINT = "final.pt"  # hjepa_core.training's name for the finished run's checkpoint
PERIODIC_CHECKPOINTS = "ckpt-*.pt"
LOGGER_CLOSE_TIMEOUT_S = 30.0  # how long a finished stage waits for MLflow before giving up on it
RAY_MAX_RETRIES = 1  # immediate retries by Ray on worker death; the queue handles the rest
MIB = 1 << 20
CHECKPOINT_ARTIFACT_DIR = "checkpoint"  # where the final checkpoint lies among an MLflow run's artifacts
# A checkpoint is copied into every MLflow run it serves; past this size only its link is logged.
CHECKPOINT_UPLOAD_MAX_BYTES = int(os.environ.get("HJEPA_MLFLOW_CHECKPOINT_MAX_MB", "512")) * MIB
CHECKPOINT_NOT_UPLOADED_TAG = "artifact.checkpoint.not_uploaded"
SHARD_COMPUTE_FILE = "compute-shard-{index:05d}.json"  # a collection shard's measured compute, beside it
SHARD_COMPUTE_GLOB = "compute-shard-*.json"


# ---------------------------------------------------------------------------------------------
# Stage bodies (plain functions)


def collect_shard_stage(payload: Mapping[str, Any], key: str, shard: int, store_uri: str) -> dict[str, Any]:
    """Collect shard `shard` of the dataset into its staging directory (one unit of fan-out)."""
    from hjepa_core.data import CollectSpec, collect_shard
    from hjepa_core.data.store import write_atomic

    meter = ComputeMeter()
    spec = CollectSpec.model_validate(payload)
    store = open_store(store_uri)
    akey = artifact_key(DATASET, key)
    if store.exists(akey):  # the dataset was finished by an earlier delivery
        return {"shard": shard, "reused": True}
    staging = store.staging(akey)
    print(f"collect shard {shard + 1}/{spec.shard_count} of dataset {key[:12]}: trajectories "
          f"{spec.shard_range(shard).start}-{spec.shard_range(shard).stop - 1}", flush=True)
    info = collect_shard(spec, shard, staging)
    print(f"collect shard {shard + 1}: {info.count} trajectories, {info.bytes} bytes", flush=True)
    record = staging / SHARD_COMPUTE_FILE.format(index=shard)
    if not record.exists():  # the first delivery to finish the shard records it (MuJoCo runs on CPU: no GPU)
        write_atomic(record, json.dumps(meter.read().to_dict(), sort_keys=True).encode())
    compute = Compute.from_dict(json.loads(record.read_text()))
    return {"shard": shard, "reused": False, "trajectories": info.count, "sha256": info.sha256, "bytes": info.bytes,
            "compute": compute.to_dict()}


def finalize_collect_stage(
    payload: Mapping[str, Any], key: str, store_uri: str, tracking: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Write the manifest once every shard exists and publish the dataset."""
    from hjepa_core.data import CollectSpec, finalize

    meter = ComputeMeter()
    spec = CollectSpec.model_validate(payload)
    store = open_store(store_uri)
    akey = artifact_key(DATASET, key)
    if not store.exists(akey):
        staging = store.staging(akey)
        manifest = finalize(spec, staging)  # names the missing shards if any
        print(f"collect: dataset {manifest.dataset_hash[:12]} of {manifest.trajectories} trajectories in "
              f"{len(manifest.shards)} shards, {manifest.total_bytes} bytes", flush=True)
        shards = [Compute.from_dict(json.loads(path.read_text()))
                  for path in sorted(staging.glob(SHARD_COMPUTE_GLOB))]
        compute = Compute.total(shards) + meter.read()
        result = {
            "metrics": {"dataset_trajectories": manifest.trajectories, "dataset_bytes": manifest.total_bytes},
            "step": 0,
            "compute": compute.to_dict(),
            "details": {
                "dataset_hash": manifest.dataset_hash,
                "shards": len(manifest.shards),
                "bytes_per_trajectory": manifest.bytes_per_trajectory,
                "policy_counts": manifest.policy_counts,
                "compute_shards": len(shards),  # shards whose compute was recorded (all, unless some predate it)
            },
        }
        _write_result(staging, result)
        store.publish(akey, staging, meta={"stage": "collect", "dataset_hash": manifest.dataset_hash})
        logger = stage_logger(tracking, store, key, "collect")
        _link(logger, store, akey)
        log_compute(logger, "collect", compute, step=0)
        _close(logger)
        store.unmark(artifact_key(TRACKED, key))
    return _result(store, akey)


def train_stage(
    payload: Mapping[str, Any],
    key: str,
    dataset_key: str,
    store_uri: str,
    tracking: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Train on the published dataset `dataset/{dataset_key}`; resume from the latest checkpoint a
    previous attempt left in the staging directory; publish the checkpoint directory."""
    from hjepa_core.configs.train import TrainSpec
    from hjepa_core.training import read_checkpoint, train

    spec = TrainSpec.model_validate(payload)
    store = open_store(store_uri)
    akey = artifact_key(CHECKPOINT, key)
    if not store.exists(akey):
        dataset = store.open_dir(artifact_key(DATASET, dataset_key))
        work = store.staging(akey)
        final = work / FINAL_CHECKPOINT
        resume_from = None if final.exists() else latest_checkpoint(work)
        if not final.exists():
            logger = stage_logger(tracking, store, key, "train")
            print(f"train {key[:12]}: {spec.train.steps} steps at batch {spec.train.batch_size} on "
                  f"{spec.train.device}" + (f", resuming from {resume_from.name}" if resume_from else ""), flush=True)
            try:
                final = train(spec, dataset, work, resume_from=resume_from, logger=PrintingLogger(logger, "train"))
                state = read_checkpoint(final)
                log_compute(logger, "train", *train_compute(state), step=int(state["step"]))
                _link(logger, store, akey, FINAL_CHECKPOINT)
                log_checkpoint(logger, final)
            finally:
                mlflow = _close(logger)
        else:
            mlflow = {}
            state = read_checkpoint(final)
        compute, flops = train_compute(state)
        for periodic in work.glob(PERIODIC_CHECKPOINTS):  # final.pt holds everything; these only served resumption
            periodic.unlink()
        result = {
            # P and D as the stage knows them (the model it built, the trajectories it loaded): every
            # consumer (fits, the demo) reads these instead of re-deriving them from the spec
            "metrics": {**_numbers(state.get("metrics", {})), **scale_facts(spec, state), **flops},
            "step": int(state["step"]),
            "compute": compute.to_dict(),
            "details": {
                "checkpoint": FINAL_CHECKPOINT,
                "collapsed": bool(state.get("collapsed", False)),
                "resumed_from": resume_from.name if resume_from else None,
                "mlflow": mlflow,
            },
        }
        _write_result(work, result)
        store.publish(akey, work, meta={"stage": "train"})
        store.unmark(artifact_key(TRACKED, key))  # published: no later execution logs again
    return _result(store, akey)


def scale_facts(spec: Any, state: Mapping[str, Any]) -> dict[str, float]:
    """`params` (P: trainable parameters of the trained model) and `trajectories` (D: those it trained on),
    under the names of `hjepa_core.scaling.FACTOR_METRICS`."""
    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.models import parameter_count
    from hjepa_core.scaling.law import FACTOR_METRICS

    config = ModelConfig.model_validate(state["model_config"])
    return {FACTOR_METRICS["P"]: float(parameter_count(config, spec.ablations)),
            FACTOR_METRICS["D"]: float(state["dataset"]["trajectories"])}


def train_compute(state: Mapping[str, Any]) -> tuple[Compute, dict[str, float]]:
    """A checkpoint's recorded compute: its seconds, and its FLOPs under their metric names (none
    for a checkpoint written before they were recorded, or by a run that took no step)."""
    recorded = state.get("compute") or {}
    flops = {name: float(recorded[name]) for name in (FLOPS_PER_STEP, FLOPS_TOTAL) if recorded.get(name) is not None}
    return Compute.from_dict(recorded), flops


def evaluate_stage(
    payload: Mapping[str, Any],
    key: str,
    checkpoint_key: str | None,
    store_uri: str,
    tracking: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Closed-loop evaluation of `checkpoint/{checkpoint_key}` (None: a baseline planner); the
    metrics, per-episode details and rollout GIFs are published as one artifact."""
    from hjepa_core.configs.evaluation import EvalSpec
    from hjepa_core.devices import resolve_device
    from hjepa_core.evaluation.evaluate import evaluate

    meter = ComputeMeter()
    spec = EvalSpec.model_validate(payload)
    store = open_store(store_uri)
    akey = artifact_key(EVALUATION, key)
    if not store.exists(akey):
        checkpoint = None
        if checkpoint_key is not None:
            checkpoint = store.open_dir(artifact_key(CHECKPOINT, checkpoint_key)) / FINAL_CHECKPOINT
        # a learned planner runs its model where the checkpoint is loaded; the baselines run on CPU
        gpus = int(checkpoint is not None and resolve_device(spec.planner.device).type == "cuda")
        with store.writer(akey, meta={"stage": "evaluate"}) as out:
            logger = stage_logger(tracking, store, key, "evaluate")
            print(f"evaluate {key[:12]}: planner {spec.planner.kind} on {spec.env.task}, "
                  f"{spec.evaluation.episodes} episodes", flush=True)
            try:
                report = evaluate(spec, checkpoint, logger=PrintingLogger(logger, "evaluate"), media_dir=out / "media")
                _link(logger, store, akey)
                compute = meter.read(gpus)  # up to its own logging (the last flush to MLflow is not counted)
                log_compute(logger, "evaluate", compute, step=spec.evaluation.episodes)
            finally:
                mlflow = _close(logger)  # uploads read the GIFs in `out`: before it moves into place
            metrics = _numbers(report)
            details = {k: v for k, v in report.items() if k not in metrics} | {"mlflow": mlflow}
            # MLflow gets the summary at step `episodes` (after the per-episode points); SQL too.
            _write_result(out, {"metrics": metrics, "step": spec.evaluation.episodes, "compute": compute.to_dict(),
                                "details": details})
        store.unmark(artifact_key(TRACKED, key))
    return _result(store, akey)


# ---------------------------------------------------------------------------------------------
# The Ray tasks


def _ray_task(stage: Callable[..., dict[str, Any]]) -> Any:
    """The stage as a Ray remote function: torch's thread pool sized to the task's CPUs, what it
    printed captured (`workers.stage_output`: in the result, or on the exception it raised), and the
    result tagged with the node that ran it."""

    @functools.wraps(stage)
    def task(*args: Any, **kwargs: Any) -> dict[str, Any]:
        _limit_torch_threads()
        node_id = ray.get_runtime_context().get_node_id()
        with captured_output() as output:
            try:
                result = stage(*args, **kwargs)
            except BaseException as error:
                failed = error
            else:
                failed = None
        if failed is not None:
            with contextlib.suppress(AttributeError, TypeError):  # an exception that takes no attributes
                setattr(failed, OUTPUT_ATTRIBUTE, output.to_dict())
            raise failed
        return result | {"node_id": node_id, RESULT_KEY: output.to_dict()}  # where it ran, for the logs

    return ray.remote(max_retries=RAY_MAX_RETRIES)(task)


run_collect_shard = _ray_task(collect_shard_stage)
run_finalize_collect = _ray_task(finalize_collect_stage)
run_train = _ray_task(train_stage)
run_evaluate = _ray_task(evaluate_stage)


@dataclass(frozen=True)
class RayResource:
    """One resource field of a job (`hjepa_core.configs.stages.Resources`) in Ray's terms."""

    option: str  # the task option that asks for it
    cluster: str  # its name in `ray.cluster_resources()`
    scale: int = 1  # Ray units per unit of the field
    default: float = 0  # what a job that does not name the field asks for
    always: bool = True  # passed even when 0: a task that names no CPUs gets one from Ray


# The one map from a job's resource fields to Ray: the task options here, the scheduler's capacity.
RAY_RESOURCES: dict[str, RayResource] = {
    "num_cpus": RayResource("num_cpus", "CPU", default=1),
    "num_gpus": RayResource("num_gpus", "GPU"),
    "memory_mb": RayResource("memory", "memory", scale=MIB, always=False),  # 0: no reservation
}


def ray_options(resources: Mapping[str, float]) -> dict[str, Any]:
    """`.options(...)` for a job's resources ({num_cpus, num_gpus, memory_mb}, as in StageSpec)."""
    options: dict[str, Any] = {}
    for name, resource in RAY_RESOURCES.items():
        value = resources.get(name, resource.default)
        if value or resource.always:
            options[resource.option] = int(value) * resource.scale if resource.scale > 1 else float(value)
    return options


def shard_count(payload: Mapping[str, Any]) -> int:
    """How many `run_collect_shard` tasks a collect payload fans out to."""
    from hjepa_core.data import CollectSpec

    return CollectSpec.model_validate(payload).shard_count


def latest_checkpoint(directory: Path) -> Path | None:
    """The periodic checkpoint with the highest step (names are zero-padded), or None."""
    found = sorted(Path(directory).glob(PERIODIC_CHECKPOINTS))
    return found[-1] if found else None


# ---------------------------------------------------------------------------------------------
# Helpers


def stage_logger(tracking: Mapping[str, Any] | None, store: ArtifactStore, key: str, stage: str) -> MetricLogger:
    """The stage's MLflow logger, naming its metrics in the stage's namespace (`train/...`, `eval/...`:
    `workers.metric_names`). Only when an earlier execution of this job may have logged
    already (a Ray or queue retry, a revived or re-adopted job: all find the job's mark) must it
    read each run back to skip the steps already there, which costs as much as the logging."""
    target = TrackingTarget.model_validate(tracking) if tracking is not None else None
    if target is None or not target.run_ids:
        return NullLogger()
    first = store.mark(artifact_key(TRACKED, key))
    return MlflowMetricLogger(target.tracking_uri, target.run_ids, resume=not first,
                              namespace=functools.partial(tracked_name, stage))


def _close(logger: MetricLogger) -> dict[str, Any]:
    """Flush MLflow logging (bounded wait); report what could not be delivered instead of failing."""
    if not isinstance(logger, MlflowMetricLogger):
        return {}
    delivered = logger.close(timeout=LOGGER_CLOSE_TIMEOUT_S)
    return {"delivered": delivered, "dropped": logger.dropped, "last_error": logger.last_error}


def _numbers(values: Mapping[str, Any]) -> dict[str, float]:
    """The numeric entries (booleans as 0/1): what SQL stores as metrics."""
    return {k: float(v) for k, v in values.items() if isinstance(v, Real)}


def _write_result(directory: Path, result: Mapping[str, Any]) -> None:
    (Path(directory) / RESULT_FILE).write_text(json.dumps(result, sort_keys=True, indent=1))


def log_compute(logger: MetricLogger, stage: str, compute: Compute, flops: Mapping[str, float] | None = None,
                step: int = 0) -> None:
    """The stage's compute into MLflow, once, at its last step: `compute/STAGE_wall_s` ... and the
    training's FLOPs (`workers.metric_names` namespaces them). The figures are the ones the stage reports
    (`Compute.to_dict`, rounded to the microsecond), so MLflow and SQL show the same number."""
    reported = compute.to_dict()
    figures = {compute_name(stage, field): reported[field] for field in COMPUTE_FIELDS}
    logger.log_metrics({**figures, **(flops or {})}, step)


def _link(logger: MetricLogger, store: ArtifactStore, akey: str, file: str | None = None) -> None:
    """Tag the MLflow runs with where the artifact lives (known before it is published), e.g.
    `artifact.checkpoint = file:///.../checkpoint/KEY/final.pt`: a link instead of a copy."""
    if isinstance(logger, MlflowMetricLogger):
        uri = store.uri_for(akey)
        logger.set_tags({f"artifact.{akey.split('/', 1)[0]}": f"{uri}/{file}" if file else uri})


def log_checkpoint(logger: MetricLogger, checkpoint: Path) -> bool:
    """Upload the finished checkpoint into each MLflow run's artifacts (`checkpoint/final.pt`), so
    the run page lists it and downloads it; one larger than CHECKPOINT_UPLOAD_MAX_BYTES keeps only
    its `artifact.checkpoint` link (every run would hold a copy). True when queued for upload."""
    if not isinstance(logger, MlflowMetricLogger) or not checkpoint.is_file():
        return False
    size = checkpoint.stat().st_size
    if size > CHECKPOINT_UPLOAD_MAX_BYTES:
        logger.set_tags({CHECKPOINT_NOT_UPLOADED_TAG: f"{size} bytes, over {CHECKPOINT_UPLOAD_MAX_BYTES}: "
                                                      "see the artifact.checkpoint link"})
        return False
    logger.log_artifact(checkpoint, f"{CHECKPOINT_ARTIFACT_DIR}/{checkpoint.name}")
    return True


def _result(store: ArtifactStore, akey: str) -> dict[str, Any]:
    """The task's result, read back from the published artifact (so every delivery of the job
    returns the same), with the artifact's record."""
    directory = store.open_dir(akey)
    completion = store.completion(akey)
    result = json.loads((directory / RESULT_FILE).read_text())
    kind = akey.split("/", 1)[0]
    result["key"] = akey
    result["artifacts"] = [{
        "name": kind,
        "kind": kind,
        "uri": store.uri_for(akey),
        "checksum": f"sha256:{completion.sha256}",
        "size_bytes": completion.bytes,
    }]
    return result


def _limit_torch_threads() -> None:
    """Use as many torch threads as CPUs Ray gave the task (no oversubscription of shared nodes)."""
    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU")
    if cpus:
        import torch

        torch.set_num_threads(max(1, int(cpus)))
