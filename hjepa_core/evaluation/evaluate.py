"""The evaluate stage: closed-loop episodes of one planner on one task, and their metrics.

`evaluate(spec, checkpoint)` is pure in its inputs: episode i resets the env with
`spec.episode_seed(i)`: `evaluation_seed(spec.seed, i)`, disjoint from every training trajectory seed, or
on the validation split `validation_run_seed(spec.seed, i)`. It seeds the planner with the same number,
so the same spec, checkpoint and seed give the same metrics on CPU (planning times aside).

The result says which planner read simulator state (`reads_state`: the MPC baseline and the oracle do; the
learned planners never can, see `episode.py`) and whether it is an upper bound (the oracle).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hjepa_core.configs.evaluation import EvalSpec
from hjepa_core.devices import resolve_device as checkpoint_device  # where a loaded checkpoint runs
from hjepa_core.envs import make_env
from hjepa_core.envs.tabletop import ACTION_DIM, STATE_DIM
from hjepa_core.evaluation.episode import EpisodeLog, FrameBuffer, ObservationPlanner, run_batch, run_episode, supports_batch
from hjepa_core.evaluation.media import nearest_frames, write_rollout_gif
from hjepa_core.evaluation.metrics import (
    episode_success,
    episode_windows,
    latent_prediction_error,
    plan_diversity,
    summarize_episodes,
)
from hjepa_core.evaluation.probe import probe_model
from hjepa_core.logging import MetricLogger, NullLogger
from hjepa_core.planning import make_planner
from hjepa_core.planning.latent import model_device
from hjepa_core.planning.observations import ObservationStack

ENCODE_CHUNK = 256  # observation stacks encoded per forward pass when building the media bank


def check_model_fits(model: Any, spec: EvalSpec) -> None:
    """A checkpoint that cannot drive this env fails here, naming the mismatched field."""
    env = spec.env
    if model.action_dim != ACTION_DIM:
        raise ValueError(
            f"action_dim: the checkpoint's action_dim={model.action_dim} does not match the {env.task!r} env's "
            f"action space ({ACTION_DIM}-d); it was trained for another task's action space"
        )
    if model.obs_mode != env.obs_mode:
        raise ValueError(f"env.obs_mode={env.obs_mode!r} but the checkpoint was trained on obs_mode={model.obs_mode!r}")
    if env.obs_mode == "pixels" and model.image_size != env.image_size:
        raise ValueError(f"env.image_size={env.image_size} but the checkpoint expects image_size={model.image_size}")
    state_dim = getattr(model, "state_dim", None)
    if env.obs_mode == "state" and state_dim is not None and state_dim != STATE_DIM:
        raise ValueError(f"state_dim: the checkpoint expects state_dim={state_dim}, the env gives {STATE_DIM}")


def load_checkpoint(checkpoint: Path, device: str = "auto") -> Any:
    """The world model of a training checkpoint (`hjepa_core.training.load_model`), in eval mode, with its
    training data's metadata (`model.task`, `model.metadata`)."""
    from hjepa_core.training import load_model  # the training package is heavy; only learned planners need it

    return load_model(Path(checkpoint), device=checkpoint_device(device))


@torch.inference_mode()
def goal_conditioned_first_actions(
    planner: ObservationPlanner, start: dict[str, np.ndarray], goals: Sequence[dict[str, np.ndarray]], seed: int
) -> list[np.ndarray]:
    """Appendix C probe: from one start, the first action planned for each goal, with the same planner seed."""
    buffer = FrameBuffer(planner.frame_stack)
    buffer.reset(start)
    history = buffer.stack()
    actions = []
    for goal in goals:
        planner.reset(ObservationStack.repeat(goal, planner.frame_stack), seed)
        actions.append(np.asarray(planner.act(history)))
    return actions


@torch.inference_mode()
def subgoal_views(model: Any, log: EpisodeLog) -> list[np.ndarray] | None:
    """Per frame, the episode frame (or goal image) nearest to the level-2 sub-goal planned there."""
    if not log.subgoals or log.subgoals[0] is None or not log.frames:
        return None
    device = model_device(model)
    buffer = FrameBuffer(model.frame_stack)
    stacks = []
    for t, obs in enumerate(log.observations):
        buffer.reset(obs) if t == 0 else buffer.push(obs)
        stacks.append(buffer.stack())
    stacks.append(ObservationStack.repeat(log.goal, model.frame_stack))
    bank = []
    for i in range(0, len(stacks), ENCODE_CHUNK):
        chunk = stacks[i : i + ENCODE_CHUNK]
        batch = {key: torch.cat([s.batch(device)[key] for s in chunk]) for key in chunk[0].arrays}
        bank.append(model.lift(model.encode_goal(batch), 2, target=True).cpu().numpy())
    images = [*log.frames, log.goal_frame]
    queries = np.stack(log.subgoals + [log.subgoals[-1]])  # the last frame shows the last step's sub-goal
    return [images[i] for i in nearest_frames(queries, np.concatenate(bank))]


def evaluate(
    spec: EvalSpec,
    checkpoint: Path | None = None,
    logger: MetricLogger | None = None,
    media_dir: Path | None = None,
) -> dict[str, Any]:
    """The stage function: evaluate the checkpoint's model (learned planners) or a baseline (no checkpoint)."""
    model = load_checkpoint(checkpoint, spec.planner.device) if checkpoint is not None else None
    return evaluate_model(spec, model, logger, media_dir)


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with `threads` torch intra-op threads (0: unchanged), then restore the setting."""
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def evaluate_model(
    spec: EvalSpec, model: Any | None, logger: MetricLogger | None = None, media_dir: Path | None = None
) -> dict[str, Any]:
    """Run `spec.evaluation.episodes` closed-loop episodes with an in-memory model (or none) and return
    their metrics (see the module docstring)."""
    with torch_threads(spec.evaluation.torch_threads):
        return _evaluate_model(spec, model, logger, media_dir)


def _evaluate_model(spec: EvalSpec, model: Any | None, logger: MetricLogger | None, media_dir: Path | None) -> dict[str, Any]:
    logger = logger or NullLogger()
    cfg = spec.evaluation
    if model is not None:
        check_model_fits(model, spec)
    planner = make_planner(spec.planner, model, spec.env)
    wants_windows = model is not None and cfg.prediction_windows > 0
    logs = run_episodes(spec, planner, logger, record=lambda i: wants_windows or i < max(cfg.media_episodes, cfg.diversity_goals))

    result: dict[str, Any] = summarize_episodes(logs, cfg.success_threshold_m)
    result["upper_bound"] = float(bool(getattr(planner, "upper_bound", False)))
    if isinstance(planner, ObservationPlanner) and not planner.reads_state and min(cfg.diversity_goals, len(logs)) >= 2:
        goals = [log.goal for log in logs[: cfg.diversity_goals]]
        firsts = goal_conditioned_first_actions(planner, logs[0].observations[0], goals, spec.episode_seed(0))
        result["plan_diversity"] = plan_diversity(firsts)
    if wants_windows:
        batch = episode_windows(logs, model.frame_stack, max(cfg.prediction_horizons), cfg.prediction_windows, spec.seed)
        batch = {key: value.to(model_device(model)) for key, value in batch.items()}
        result.update(latent_prediction_error(model, batch, cfg.prediction_horizons, spec.planner.objective.distance))
    if model is not None and cfg.probe.states and getattr(planner, "scores_energy", True):
        result.update(probe_model(model, spec.planner, spec.env, cfg.probe))
    logger.log_metrics({k: float(v) for k, v in result.items()}, step=cfg.episodes)
    if media_dir is not None:
        write_media(logs[: cfg.media_episodes], model, Path(media_dir), spec, logger)

    result.update(planner=spec.planner.kind, task=spec.env.task, seed=spec.seed, split=spec.split, episode_seeds=[log.seed for log in logs])
    if model is not None:
        metadata = getattr(model, "metadata", None) or {}
        # may differ from the task (the paper reuses models), or name several: "reach+push" for a mixed collection
        result["checkpoint_task"] = "+".join(getattr(model, "tasks", ())) or getattr(model, "task", None)
        result["checkpoint_step"] = metadata.get("step")
        result["checkpoint_collapsed"] = metadata.get("collapsed")
    return result


def run_episodes(spec: EvalSpec, planner: Any, logger: MetricLogger, record: Any) -> list[EpisodeLog]:
    """Episode i on seed spec.episode_seed(i); `record(i)` says whether to keep its observations. All in
    lockstep (`evaluation.batched`, `run_batch`) or one after another: the same episodes either way."""
    cfg = spec.evaluation
    episodes = range(cfg.episodes)
    seeds = [spec.episode_seed(i) for i in episodes]
    if cfg.batched and supports_batch(planner):
        envs = []
        try:
            envs.extend(make_env(spec.env) for _ in episodes)
            logs = run_batch(envs, planner, seeds, [record(i) for i in episodes], [i < cfg.media_episodes for i in episodes])
        finally:
            for env in envs:
                env.close()
    else:
        env = make_env(spec.env)
        try:
            logs = [run_episode(env, planner, seeds[i], record=record(i), media=i < cfg.media_episodes) for i in episodes]
        finally:
            env.close()
    for i, log in enumerate(logs):
        final, ever = episode_success(log, cfg.success_threshold_m)
        logger.log_metrics(
            {"episode_success": float(final), "episode_ever_success": float(ever),
             "episode_final_distance": log.distances[-1]},
            step=i,
        )
    return logs


def write_media(logs: Sequence[EpisodeLog], model: Any | None, media_dir: Path, spec: EvalSpec, logger: MetricLogger) -> None:
    """One GIF per episode: frames | goal image | nearest view of the level-2 sub-goal (when there is one)."""
    cfg = spec.evaluation
    for i, log in enumerate(logs):
        path = write_rollout_gif(
            media_dir / f"episode_{i:03d}_seed_{log.seed}.gif",
            log.frames,
            log.goal_frame,
            subgoal_views(model, log) if model is not None else None,
            fps=cfg.media_fps,
            scale=cfg.media_scale,
        )
        logger.log_artifact(path, f"media/{path.name}")
