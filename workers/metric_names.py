"""The one place that says what a metric is called where (no MLflow import: the CLI reads it too).

The stages report bare names (`loss`, `rankme_l1`, `success_rate`, `episode_success`, ...), and SQL,
the API, `hjepa runs`, fits and the demo keep those names. In MLflow a stage's metrics are
namespaced by where they come from, so that its metric list groups them and per-episode series do
not sit between the training curves:

    train/NAME          the train stage's curves (step: the training step)
    eval/NAME           the evaluation's summary (step: the number of episodes)
    eval/episode/NAME   one point per episode (step: the episode's index); the evaluate stage
                        reports these as `episode_NAME` (hjepa_core.evaluation.evaluate)
    compute/NAME        what the stages cost (compute accounting, `hjepa_core.compute`), whichever stage
                        logs it: `STAGE_wall_s`, `STAGE_cpu_s`, `STAGE_gpu_s` for collect, train
                        and evaluate (logged once, at the stage's last step), and the training's
                        `flops_per_step` and `flops_total`

Where they are stored: the FLOPs are metrics of the train stage (SQL's metrics table, like `params`;
`flops_total` is the fits' factor C); a stage's seconds are columns of its job (`jobs.wall_s`,
`cpu_s`, `gpu_s`), which the API shows as each run's `compute` under the names above
(`compute_name`), so `--columns train_cpu_s` (or `compute/train_cpu_s`) picks them too.

`tracked_name` maps a stage's bare name to its MLflow name; `stored_name` maps either form back to
the bare name, so a name copied from the MLflow UI (`eval/success_rate`) works wherever the service
takes a metric name (`--metric`, `--columns`, a fit's target and factors).
"""

from __future__ import annotations

from hjepa_core.compute import FIELDS as COMPUTE_FIELDS
from hjepa_core.compute import FLOPS_PER_STEP, FLOPS_TOTAL

TRAIN = "train/"
EVAL = "eval/"
EVAL_EPISODE = "eval/episode/"
FIT = "fit/"  # a fit run's estimates and diagnostics (service.fits), in its sweeps' experiments
COMPUTE = "compute/"  # what the stages cost: their seconds and the training's FLOPs
EPISODE_KEY_PREFIX = "episode_"  # how the evaluate stage names its per-episode points
STAGE_NAMESPACES = {"train": TRAIN, "evaluate": EVAL}  # stage -> the namespace of its metrics
NAMESPACES = (EVAL_EPISODE, EVAL, TRAIN, COMPUTE)  # longest first: eval/episode/ before eval/
COMPUTE_STAGES = ("collect", "train", "evaluate")  # the stages whose seconds are accounted (Stage's values)


def compute_name(stage: str, field: str) -> str:
    """The bare name of a stage's measured seconds, e.g. `train_cpu_s` (field: wall_s, cpu_s, gpu_s)."""
    return f"{stage}_{field}"


COMPUTE_NAMES = frozenset({compute_name(s, f) for s in COMPUTE_STAGES for f in COMPUTE_FIELDS}
                          | {FLOPS_PER_STEP, FLOPS_TOTAL})

SUCCESS_RATE = "success_rate"  # the evaluation's headline metric (hjepa_core.evaluation.metrics)


def tracked_name(stage: str, key: str) -> str:
    """The MLflow name of metric `key` reported by `stage` (a stage without a namespace: `key`; a
    compute figure: `compute/key`, whichever stage reports it)."""
    if key in COMPUTE_NAMES:
        return COMPUTE + key
    namespace = STAGE_NAMESPACES.get(stage)
    if namespace is None:
        return key
    if namespace == EVAL and key.startswith(EPISODE_KEY_PREFIX):
        return EVAL_EPISODE + key.removeprefix(EPISODE_KEY_PREFIX)
    return namespace + key


def stored_name(name: str) -> str:
    """The bare name SQL stores for `name`, given bare or as MLflow shows it (`eval/episode/success`
    -> `episode_success`, `eval/success_rate` -> `success_rate`, `train/loss` -> `loss`,
    `compute/flops_total` -> `flops_total`)."""
    if name.startswith(EVAL_EPISODE):
        return EPISODE_KEY_PREFIX + name.removeprefix(EVAL_EPISODE)
    for namespace in (EVAL, TRAIN, COMPUTE):
        if name.startswith(namespace):
            return name.removeprefix(namespace)
    return name


def eval_name(key: str) -> str:
    """The MLflow name of an evaluation metric, e.g. `eval/success_rate`."""
    return tracked_name("evaluate", key)
