"""The one place that says what a metric is called where (no MLflow import: the CLI reads it too).

The stages report bare names (`loss`, `rankme_l1`, `success_rate`, `episode_success`, ...), and SQL,
the API, `hjepa runs`, fits and the demo keep those names. In MLflow a stage's metrics are
namespaced by where they come from, so that its metric list groups them and per-episode series do
not sit between the training curves:

    train/NAME          the train stage's curves (step: the training step)
    eval/NAME           the evaluation's summary (step: the number of episodes)
    eval/episode/NAME   one point per episode (step: the episode's index); the evaluate stage
                        reports these as `episode_NAME` (hjepa_core.evaluation.evaluate)

`tracked_name` maps a stage's bare name to its MLflow name; `stored_name` maps either form back to
the bare name, so a name copied from the MLflow UI (`eval/success_rate`) works wherever the service
takes a metric name (`--metric`, `--columns`, a fit's target and factors).
"""

from __future__ import annotations

TRAIN = "train/"
EVAL = "eval/"
EVAL_EPISODE = "eval/episode/"
FIT = "fit/"  # a fit run's estimates and diagnostics (service.fits), in its sweeps' experiments
EPISODE_KEY_PREFIX = "episode_"  # how the evaluate stage names its per-episode points
STAGE_NAMESPACES = {"train": TRAIN, "evaluate": EVAL}  # stage -> the namespace of its metrics
NAMESPACES = (EVAL_EPISODE, EVAL, TRAIN)  # longest first: eval/episode/ before eval/

SUCCESS_RATE = "success_rate"  # the evaluation's headline metric (hjepa_core.evaluation.metrics)


def tracked_name(stage: str, key: str) -> str:
    """The MLflow name of metric `key` reported by `stage` (a stage without a namespace: `key`)."""
    namespace = STAGE_NAMESPACES.get(stage)
    if namespace is None:
        return key
    if namespace == EVAL and key.startswith(EPISODE_KEY_PREFIX):
        return EVAL_EPISODE + key.removeprefix(EPISODE_KEY_PREFIX)
    return namespace + key


def stored_name(name: str) -> str:
    """The bare name SQL stores for `name`, given bare or as MLflow shows it (`eval/episode/success`
    -> `episode_success`, `eval/success_rate` -> `success_rate`, `train/loss` -> `loss`)."""
    if name.startswith(EVAL_EPISODE):
        return EPISODE_KEY_PREFIX + name.removeprefix(EVAL_EPISODE)
    for namespace in (EVAL, TRAIN):
        if name.startswith(namespace):
            return name.removeprefix(namespace)
    return name


def eval_name(key: str) -> str:
    """The MLflow name of an evaluation metric, e.g. `eval/success_rate`."""
    return tracked_name("evaluate", key)
