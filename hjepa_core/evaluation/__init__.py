"""Closed-loop evaluation (paper §IV-F, §VII-E, Tables I-II, Appendix C).

    result = evaluate(spec, checkpoint)        # the stage function; `checkpoint=None` for a baseline
    result = evaluate_model(spec, model)       # the same with a model already in memory

Episodes (`episode.py`) keep learned planners on observations only; metrics (`metrics.py`) are computed
from episode logs and stored runs; media (`media.py`) are GIFs of frames beside the goal image.
"""

from hjepa_core.evaluation.episode import EpisodeLog, FrameBuffer, ObservationPlanner, StatePlanner, run_episode
from hjepa_core.evaluation.evaluate import check_model_fits, evaluate, evaluate_model, load_checkpoint
from hjepa_core.evaluation.metrics import (
    aggregate_seeds,
    consistency_sigma,
    episode_success,
    iterations_to_threshold,
    latent_prediction_error,
    plan_diversity,
    summarize_episodes,
)

__all__ = [
    "EpisodeLog",
    "FrameBuffer",
    "ObservationPlanner",
    "StatePlanner",
    "aggregate_seeds",
    "check_model_fits",
    "consistency_sigma",
    "episode_success",
    "evaluate",
    "evaluate_model",
    "iterations_to_threshold",
    "latent_prediction_error",
    "load_checkpoint",
    "plan_diversity",
    "run_episode",
    "summarize_episodes",
]
