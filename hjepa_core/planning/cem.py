"""Cross-entropy method over action sequences, batched over candidates (paper §IV-E, Algorithm 1, Table VII).

Receding horizon: `plan` optimises an H-step sequence and returns the best candidate; the caller executes its
first action and calls `plan` again at the next step. Three details made CEM planning work for peer projects
(DINO-WM, TD-MPC2) and are built in:

- warm start: each step starts from the previous step's final mean shifted by one step (the freed last step
  is zero), instead of from scratch, unless the caller gives a start (an action proposal, TD-MPC2's way);
- a floor on the sampling std, so the refit distribution never collapses onto a single sequence;
- bounded actions: every sampled action is clipped to the env's box [-1, 1] and, if configured, scaled down
  to an L2 norm of at most `action_norm_bound`.

Optionally the sampling noise is colored (`CEMConfig.noise_beta`, iCEM, `hjepa_core.planning.noise`), and the
best candidates of each iteration compete again in the next (`CEMConfig.keep_elites`, iCEM's elite carry-over;
a caller may carry them into its next plan too).

All candidates of an iteration are scored in one batched call on the planner's device.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from hjepa_core.configs.planner import CEMConfig
from hjepa_core.planning.noise import colored_noise

ACTION_LOW, ACTION_HIGH = -1.0, 1.0  # the env's normalised action box

ScoreFn = Callable[[torch.Tensor], torch.Tensor]
"""Maps candidate sequences [N, H, A] to scores [N]; higher is better (J of Eq. 14 or a negated cost)."""
BatchScoreFn = Callable[[torch.Tensor], torch.Tensor]
"""The same for several episodes at once: candidates [R, N, H, A] -> scores [R, N]."""


def bound_actions(actions: torch.Tensor, norm_bound: float | None) -> torch.Tensor:
    """Clip to the action box, then shrink any action vector whose L2 norm exceeds `norm_bound`."""
    actions = actions.clamp(ACTION_LOW, ACTION_HIGH)
    if norm_bound is None:
        return actions
    norms = actions.norm(dim=-1, keepdim=True)
    return actions * (norm_bound / norms.clamp_min(norm_bound))


def refit(candidates: torch.Tensor, scores: torch.Tensor, elites: int, std_floor: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The CEM update: mean and std (floored) of the `elites` highest-scoring candidates."""
    top = scores.topk(elites).indices
    elite = candidates[top]
    return elite.mean(0), elite.std(0, unbiased=False).clamp_min(std_floor)


def shift(mean: torch.Tensor) -> torch.Tensor:
    """Warm start for the next step: drop the executed first step, append a zero action."""
    return torch.cat([mean[1:], torch.zeros_like(mean[:1])])


class CEM:
    """Stateful receding-horizon CEM; `reset(seed)` at each episode start, then `plan(score)` every step."""

    def __init__(self, cfg: CEMConfig, action_dim: int, device: torch.device | str = "cpu") -> None:
        self.cfg = cfg
        self.action_dim = action_dim
        self.device = torch.device(device)
        self.generator = torch.Generator(device=self.device)
        self.mean = self._zeros()
        self.final_mean = self._zeros()  # the last plan's final sampling mean, before the warm start's shift
        self.final_elites: torch.Tensor | None = None  # its last kept elites (`CEMConfig.keep_elites`)
        self.last_score = float("-inf")  # J of the last returned sequence
        self.reset(0)

    def _zeros(self) -> torch.Tensor:
        return torch.zeros(self.cfg.horizon, self.action_dim, device=self.device)

    def reset(self, seed: int) -> None:
        self.generator.manual_seed(seed)
        self.mean = self._zeros()
        self.final_mean = self._zeros()
        self.final_elites = None

    def sample(self, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        noise = colored_noise(
            (self.cfg.samples, *mean.shape), self.cfg.noise_beta, self.generator, self.device, mean.dtype
        )
        return bound_actions(mean + std * noise, self.cfg.action_norm_bound)

    @torch.inference_mode()
    def plan(self, score: ScoreFn, start: torch.Tensor | None = None, carried: torch.Tensor | None = None) -> torch.Tensor:
        """Return the best sequence found [H, A]; remember the (shifted) final mean for the next step.
        `start` [H, A] (e.g. an action proposal) replaces the warm start as the first sampling mean; `carried`
        [E, H, A] (e.g. the previous plan's `final_elites`) joins the first iteration's candidates."""
        cfg = self.cfg
        mean = start if start is not None else self.mean if cfg.warm_start else self._zeros()
        std = torch.full_like(mean, cfg.std_init)
        best, best_score = mean, -float("inf")
        kept = carried[: cfg.keep_elites] if carried is not None and cfg.keep_elites else None
        for _ in range(cfg.iterations):
            candidates = self.sample(mean, std)
            if kept is not None:  # iCEM: the best candidates so far compete again instead of fresh samples
                candidates[-len(kept):] = kept
            scores = score(candidates)
            if scores.shape != (cfg.samples,):
                raise ValueError(f"the score function must return [{cfg.samples}] scores, got {tuple(scores.shape)}")
            i = int(scores.argmax())
            if float(scores[i]) > best_score:
                best, best_score = candidates[i], float(scores[i])
            if cfg.keep_elites:
                kept = candidates[scores.topk(cfg.keep_elites).indices]
            mean, std = refit(candidates, scores, cfg.elites, cfg.std_floor)
        self.final_mean = mean
        self.final_elites = kept
        self.mean = shift(mean) if cfg.warm_start else self._zeros()
        self.last_score = best_score
        return best


def batch_refit(candidates: torch.Tensor, scores: torch.Tensor, elites: int, std_floor: float) -> tuple[torch.Tensor, torch.Tensor]:
    """`refit` for each episode of a batch: candidates [R, N, H, A], scores [R, N] -> mean, std [R, H, A]."""
    top = scores.topk(elites, dim=-1).indices  # sorted like `refit`'s, so the elite sums add in the same order
    elite = candidates.gather(1, top[:, :, None, None].expand(-1, -1, *candidates.shape[2:]))
    return elite.mean(1), elite.std(1, unbiased=False).clamp_min(std_floor)


class BatchCEM:
    """`CEM` for several episodes at once: one sampling state and one seeded generator per episode, and every
    episode's candidates scored in one call.

    Row b draws its noise from its own generator, exactly the draws `CEM` makes for that episode alone, so an
    episode's plans do not depend on which others share its batch. `reset(seeds)` starts a batch of episodes;
    `plan(score, rows)` plans the rows still running (finished episodes drop out), `score` mapping candidates
    [R, N, H, A] to scores [R, N].
    """

    def __init__(self, cfg: CEMConfig, action_dim: int, device: torch.device | str = "cpu") -> None:
        self.cfg = cfg
        self.action_dim = action_dim
        self.device = torch.device(device)
        self.reset([0])

    def _zeros(self, rows: int) -> torch.Tensor:
        return torch.zeros(rows, self.cfg.horizon, self.action_dim, device=self.device)

    def reset(self, seeds: list[int]) -> None:
        self.generators = [torch.Generator(device=self.device).manual_seed(seed) for seed in seeds]
        self.mean = self._zeros(len(seeds))
        self.final_mean = self._zeros(len(seeds))
        self.final_elites: torch.Tensor | None = None  # [B, E, H, A] once a plan kept elites
        self.last_score = torch.full((len(seeds),), float("-inf"), device=self.device)

    def sample(self, rows: list[int], mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        shape = (self.cfg.samples, *mean.shape[1:])
        noise = torch.stack([
            colored_noise(shape, self.cfg.noise_beta, self.generators[r], self.device, mean.dtype) for r in rows
        ])
        return bound_actions(mean[:, None] + std[:, None] * noise, self.cfg.action_norm_bound)

    @torch.inference_mode()
    def plan(self, score: BatchScoreFn, rows: list[int], start: torch.Tensor | None = None,
             carried: torch.Tensor | None = None) -> torch.Tensor:
        """The best sequence of each row [R, H, A], as `CEM.plan` finds it for that episode alone; `start`
        [R, H, A] and `carried` [R, E, H, A] as there."""
        cfg, index = self.cfg, torch.tensor(rows, device=self.device)
        mean = start if start is not None else self.mean[index] if cfg.warm_start else self._zeros(len(rows))
        std = torch.full_like(mean, cfg.std_init)
        best, best_score = mean.clone(), torch.full((len(rows),), float("-inf"), device=self.device)
        kept = carried[:, : cfg.keep_elites] if carried is not None and cfg.keep_elites else None
        picked = torch.arange(len(rows), device=self.device)
        for _ in range(cfg.iterations):
            candidates = self.sample(rows, mean, std)
            if kept is not None:
                candidates[:, -kept.shape[1]:] = kept
            scores = score(candidates)
            if scores.shape != (len(rows), cfg.samples):
                raise ValueError(f"the score function must return [{len(rows)}, {cfg.samples}] scores, got {tuple(scores.shape)}")
            top, i = scores.max(-1)
            better = top > best_score
            best = torch.where(better[:, None, None], candidates[picked, i], best)
            best_score = torch.where(better, top, best_score)
            if cfg.keep_elites:
                kept = candidates.gather(1, scores.topk(cfg.keep_elites, dim=-1).indices[:, :, None, None]
                                         .expand(-1, -1, *candidates.shape[2:]))
            mean, std = batch_refit(candidates, scores, cfg.elites, cfg.std_floor)
        self.final_mean[index] = mean
        if kept is not None:
            if self.final_elites is None:
                self.final_elites = kept.new_zeros(len(self.generators), *kept.shape[1:])
            self.final_elites[index] = kept
        self.mean[index] = shift_rows(mean) if cfg.warm_start else self._zeros(len(rows))
        self.last_score[index] = best_score
        return best

    def elites_of(self, rows: list[int]) -> torch.Tensor | None:
        """The rows' kept elites of their last plan (what `CEM.final_elites` is for one episode), or None."""
        return None if self.final_elites is None else self.final_elites[torch.tensor(rows, device=self.device)]


def shift_rows(mean: torch.Tensor) -> torch.Tensor:
    """`shift` of each row [R, H, A]."""
    return torch.cat([mean[:, 1:], torch.zeros_like(mean[:, :1])], dim=1)
