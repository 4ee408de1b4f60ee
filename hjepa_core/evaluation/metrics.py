"""Evaluation metrics (paper §IV-F, §VII-E, Table I, Appendix C), computed from episode logs and stored runs.

σ across seeds is the sample standard deviation (ddof = 1; 0 for a single seed), the paper's "consistency".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import combinations
from typing import Any

import numpy as np
import torch

from hjepa_core.evaluation.episode import EpisodeLog
from hjepa_core.planning.objective import latent_distance


def episode_success(log: EpisodeLog, threshold_m: float | None = None) -> tuple[bool, bool]:
    """(success at the episode's end, success at any step). threshold None: the env's own success flag."""
    if not log.distances:
        raise ValueError(f"episode {log.seed} has no steps")
    if threshold_m is None:
        return log.successes[-1], any(log.successes)
    return log.distances[-1] < threshold_m, min(log.distances) < threshold_m


def sample_std(values: Sequence[float]) -> float:
    """σ with ddof = 1 (0 for fewer than two values)."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def summarize_episodes(logs: Sequence[EpisodeLog], threshold_m: float | None = None) -> dict[str, float]:
    """Success (final and ever), final distance, planning time per action over one run's episodes."""
    if not logs:
        raise ValueError("no episodes to summarise")
    outcomes = [episode_success(log, threshold_m) for log in logs]
    final = [float(f) for f, _ in outcomes]
    ever = [float(e) for _, e in outcomes]
    distances = [log.distances[-1] for log in logs]
    plan_ms = [ms for log in logs for ms in log.plan_ms]
    return {
        "episodes": float(len(logs)),
        "success_rate": float(np.mean(final)),
        "ever_success_rate": float(np.mean(ever)),
        "final_distance_mean": float(np.mean(distances)),
        "final_distance_std": sample_std(distances),
        "plan_ms_per_action": float(np.mean(plan_ms)),
        "reads_state": float(any(log.reads_state for log in logs)),
    }


def consistency_sigma(success_rates: Sequence[float]) -> float:
    """Table I "Consistency (σ)": standard deviation of success across seeds."""
    if not success_rates:
        raise ValueError("consistency needs at least one seed's success rate")
    return sample_std(success_rates)


def aggregate_seeds(per_seed: Mapping[int, Mapping[str, float]]) -> dict[str, Any]:
    """Mean and σ across run seeds of every numeric metric; per-seed success kept as a list."""
    if not per_seed:
        raise ValueError("no seeds to aggregate")
    seeds = sorted(per_seed)
    keys = sorted(set.intersection(*(set(m) for m in per_seed.values())))
    out: dict[str, Any] = {"seeds": seeds}
    for key in keys:
        values = [float(per_seed[s][key]) for s in seeds]
        out[f"{key}_mean"] = float(np.mean(values))
        out[f"{key}_std"] = sample_std(values)
    out["per_seed_success"] = [float(per_seed[s]["success_rate"]) for s in seeds] if "success_rate" in keys else []
    return out


def iterations_to_threshold(success_by_iteration: Sequence[float], threshold: float) -> int | None:
    """Table I "Iterations": the first tuning iteration (1-based) whose success reaches `threshold`.

    `success_by_iteration` holds the success rate of each stored run in the order the runs were made (one
    redesign/tuning cycle each); None when no run crossed the threshold yet."""
    for i, success in enumerate(success_by_iteration, start=1):
        if success >= threshold:
            return i
    return None


def plan_diversity(first_actions: Sequence[np.ndarray]) -> float:
    """Appendix C goal-conditioned plan diversity: mean pairwise L2 distance between the first actions planned
    from one start for different goals (same planner seed, so only the goal differs). 0 means goal-blind."""
    if len(first_actions) < 2:
        raise ValueError("plan diversity needs plans for at least two goals")
    pairs = [float(np.linalg.norm(np.asarray(a) - np.asarray(b))) for a, b in combinations(first_actions, 2)]
    return float(np.mean(pairs))


def _goal_token(model: Any, batch: Mapping[str, torch.Tensor], keys: Sequence[str]) -> torch.Tensor | None:
    """Level 1's conditioning from the window's goal stack, as the flat planner builds it (None without one)."""
    goal = {key: batch[f"goal_{key}"] for key in keys if f"goal_{key}" in batch}
    if not goal:
        return None
    z_goal = model.encode_goal(goal)
    return z_goal if model.levels == 1 else model.lift(z_goal, 2, target=True)


@torch.inference_mode()
def latent_prediction_error(
    model: Any, batch: Mapping[str, torch.Tensor], horizons: Sequence[int], distance: str = "l1"
) -> dict[str, float]:
    """Appendix C predictive latent accuracy over several horizons, on held-out windows.

    `batch` follows the training-window contract of `hjepa_core.data.windows` (segments t-k+1 ... t+R,
    `actions[:, k-1+j]` = a_{t+j}, the goal stack). The level-1 rollout from z_t under the recorded actions,
    conditioned on the goal as the flat planner conditions it, is compared with the target-encoder embedding
    of the stack at t+h, for each h.
    """
    k = model.frame_stack
    keys = [key for key in ("pixels", "state", "proprio") if key in batch]
    longest = max(horizons)
    if batch[keys[0]].shape[1] < k + longest:
        raise ValueError(f"windows of {batch[keys[0]].shape[1]} steps are too short for horizon {longest}")
    z = model.encode({key: batch[key][:, :k] for key in keys})
    actions = batch["actions"][:, k - 1 : k - 1 + longest]
    predicted = model.rollout(z, actions, _goal_token(model, batch, keys))
    errors = {}
    for h in horizons:
        target = model.encode_goal({key: batch[key][:, h : h + k] for key in keys})
        errors[f"latent_error_h{h}"] = float(latent_distance(predicted[:, h - 1], target, distance).mean())
    return errors


def episode_windows(
    logs: Sequence[EpisodeLog], frame_stack: int, horizon: int, count: int, seed: int
) -> dict[str, torch.Tensor]:
    """Held-out windows cut from recorded evaluation episodes, in the training-window batch contract.

    Start times t lie in [k-1, T-R], so no window needs padding; the goal stack is the episode's goal
    observation repeated k times."""
    rng = np.random.default_rng(seed)
    starts = [
        (log, t)
        for log in logs
        if log.observations and log.goal is not None
        for t in range(frame_stack - 1, len(log.actions) - horizon + 1)
    ]
    if not starts:
        raise ValueError(f"no recorded episode is long enough for frame_stack={frame_stack}, horizon={horizon}")
    chosen = [starts[i] for i in sorted(rng.choice(len(starts), size=min(count, len(starts)), replace=False))]
    keys = [key for key in ("pixels", "state", "proprio") if key in chosen[0][0].observations[0]]
    batch: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    batch.update({f"goal_{key}": [] for key in keys})
    batch["actions"] = []
    for log, t in chosen:
        span = range(t - frame_stack + 1, t + horizon + 1)
        for key in keys:
            batch[key].append(np.stack([log.observations[i][key] for i in span]))
            batch[f"goal_{key}"].append(np.stack([log.goal[key]] * frame_stack))
        # Segment index j holds a_{t-k+1+j}; the last index has no action in the window, use zeros.
        acts = [log.actions[i] if i < len(log.actions) else np.zeros_like(log.actions[0]) for i in span]
        batch["actions"].append(np.stack(acts))
    return {key: torch.from_numpy(np.stack(value)) for key, value in batch.items()}
