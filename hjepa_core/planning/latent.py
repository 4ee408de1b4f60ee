"""What the flat and hierarchical planners share: a world model, a CEM, and observations only.

A learned planner is built from a model and its config, never from an env. It receives the goal
observation at `reset` and the last k observations at `act`, both as read-only `ObservationStack`s, so no
code path leads from it to simulator state (a planner that reads simulator state leaks the answer into the
evaluation, a failure seen in peer projects).

The world model is anything with the planning interface of `hjepa_core.models` (`HJEPA`):
`levels`, `strides`, `latent_dims`, `action_dim`, `frame_stack`, `encode`, `encode_goal`, `lift`,
`rollout`, `propose_subgoal`, and optionally `action_proposal` / `propose_action` / `proposal_rollout`.

With an action proposal (the paper's "short action proposal", `hjepa_core.models.proposal`) and
`planner.use_proposal` (the default; off, CEM plans on the energy alone, as the paper's planner does), CEM plans
around it: each step starts from the proposal rolled out in the model (`CEMConfig.proposal_start`), and
each candidate pays `ObjectiveConfig.proposal_weight` times its squared distance from what the proposal
would do at the candidate's own predicted states.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.devices import resolve_device
from hjepa_core.planning.cem import CEM, BatchCEM
from hjepa_core.planning.objective import planning_objective, proposal_deviation
from hjepa_core.planning.observations import ObservationStack

RolloutScore = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""(predicted z1 [N, H, D1], actions [N, H, A]) -> J [N] (Eq. 14, higher is better)."""


def model_device(model: Any) -> torch.device:
    params = getattr(model, "parameters", None)
    first = next(iter(params()), None) if params else None
    return first.device if first is not None else torch.device("cpu")


def planner_device(requested: str, model: Any | None) -> torch.device:
    """`auto` runs the planner where the model lives (CPU when there is no model); otherwise the one rule."""
    if requested == "auto":
        return model_device(model) if model is not None else torch.device("cpu")
    return resolve_device(requested, "planner.device")


def per_row(fn: Callable[..., torch.Tensor], *tensors: torch.Tensor) -> torch.Tensor:
    """`fn` of each row of `tensors` [R, ...] on its own, as one episode alone computes it, stacked [R, ...].

    The batched path runs its per-episode work (encoding, lifts, sub-goals: one row each) this way and only the
    CEM candidates' rollouts (R x samples rows) as one batch: a matrix product of one row can round differently
    from the same row in a batch of several, and planning rounds the same as an episode played alone."""
    return torch.cat([fn(*(t[i : i + 1] for t in tensors)) for i in range(len(tensors[0]))])


def per_candidate(rows_tensor: torch.Tensor, latents: torch.Tensor) -> torch.Tensor:
    """A per-episode tensor [R, ...] repeated for each of its candidates, row-major like the rollouts
    `latents` [R*N, ...] it is compared with: [R*N, ...] (a single row [1, ...] is the same as broadcast)."""
    return rows_tensor.repeat_interleave(latents.shape[0] // rows_tensor.shape[0], 0)


class LatentPlanner:
    """Base of the learned planners: subclasses say which conditioning token and target the CEM scores."""

    reads_state = False
    scores_energy = True  # CEM maximises the energy (Eq. 14): what the energy-landscape probe measures

    def __init__(self, cfg: PlannerConfig, model: Any) -> None:
        self.cfg = cfg
        self.model = model
        self.device = planner_device(cfg.device, model)
        if model_device(model) != self.device:
            raise ValueError(f"planner.device={cfg.device!r} resolves to {self.device}, the model is on {model_device(model)}")
        self.cem = CEM(cfg.cem, model.action_dim, self.device)
        self.batch_cem = BatchCEM(cfg.cem, model.action_dim, self.device)  # `reset_batch` / `act_batch`
        self.goals_z1: torch.Tensor | None = None  # the batch's goal embeddings [B, D1]
        self.last_subgoals: torch.Tensor | None = None  # the level-2 sub-goals of the last batched step [R, D2]
        self.goal_z1: torch.Tensor | None = None
        self.last_subgoal: torch.Tensor | None = None  # the level-2 sub-goal of the last step, if any

    @property
    def frame_stack(self) -> int:
        return self.model.frame_stack

    @torch.inference_mode()
    def reset(self, goal: ObservationStack, seed: int) -> None:
        """A new episode: embed the goal once with the target encoder (how training embeds goals), reseed CEM."""
        self.goal_z1 = self.model.encode_goal(goal.batch(self.device))  # [1, D1]
        self.last_subgoal = None
        self.cem.reset(seed)

    @property
    def uses_proposal(self) -> bool:
        """Whether CEM plans around the model's action proposal (`planner.use_proposal`, models with a fitted one)."""
        return self.cfg.use_proposal and getattr(self.model, "action_proposal", None) is not None

    @torch.inference_mode()
    def act(self, history: ObservationStack) -> np.ndarray:
        z1, token, score = self.prepare(history)
        start = None
        if self.uses_proposal and token is not None and self.cfg.cem.proposal_start:
            start = self.model.proposal_rollout(z1, token, self.cfg.cem.horizon)[0]
        return self.cem.plan(score, start)[0].cpu().numpy().astype(np.float32)

    @torch.inference_mode()
    def sequence_scorer(self, history: ObservationStack) -> Callable[[torch.Tensor], torch.Tensor]:
        """The function CEM maximises from this history: action sequences [N, H, A] -> J [N] (Eq. 14).
        The energy-landscape probe scores its candidates with the same function."""
        return self.prepare(history)[2]

    def prepare(self, history: ObservationStack) -> tuple[torch.Tensor, torch.Tensor | None, Callable[[torch.Tensor], torch.Tensor]]:
        """Encode the history once: (z1 [1, D1], level 1's token [1, Dc] | None, the sequence score)."""
        if self.goal_z1 is None:
            raise RuntimeError("call reset(goal, seed) before planning")
        z1 = self.model.encode(history.batch(self.device))  # [1, D1]
        token, score_fn = self.scorer(z1)
        weight = self.cfg.objective.proposal_weight if self.uses_proposal and token is not None else 0.0

        def score(actions: torch.Tensor) -> torch.Tensor:
            n = actions.shape[0]
            token_n = token.expand(n, -1) if token is not None else None
            return self.rollout_score(z1.expand(n, -1), token_n, actions, score_fn, weight)

        return z1, token, score

    def rollout_score(self, z1: torch.Tensor, token: torch.Tensor | None, actions: torch.Tensor,
                      score_fn: RolloutScore, weight: float) -> torch.Tensor:
        """J [N] of candidates [N, H, A] rolled out from z1 [N, D1] with tokens [N, Dc] | None, less the
        proposal term when `weight`."""
        latents = self.model.rollout(z1, actions, token)
        j = score_fn(latents, actions)
        if weight:
            states = torch.cat([z1[:, None], latents[:, :-1]], dim=1)  # z_t … z_{t+H-1}
            j = j - weight * proposal_deviation(actions, self.model.propose_action(states, token[:, None]))
        return j

    # Several episodes at once (`hjepa_core.evaluation.episode.run_batch`): row b of the batch is episode b,
    # planned as `reset` / `act` plan it alone, with its own seeded CEM stream (`BatchCEM`).

    @torch.inference_mode()
    def reset_batch(self, goals: list[ObservationStack], seeds: list[int]) -> None:
        """New episodes, one per goal: embed each goal (one at a time, as `reset` does), reseed each row's CEM."""
        self.goals_z1 = torch.cat([self.model.encode_goal(goal.batch(self.device)) for goal in goals])  # [B, D1]
        self.last_subgoals = None
        self.batch_cem.reset(seeds)

    @torch.inference_mode()
    def act_batch(self, histories: list[ObservationStack], rows: list[int]) -> np.ndarray:
        """The first action [R, A] for each live episode `rows` (indices into the batch) from its history."""
        z1, token, score = self.batch_prepare(histories, rows)
        start = None
        if self.uses_proposal and token is not None and self.cfg.cem.proposal_start:
            start = per_row(lambda z, c: self.model.proposal_rollout(z, c, self.cfg.cem.horizon), z1, token)
        return self.batch_cem.plan(score, rows, start)[:, 0].cpu().numpy().astype(np.float32)

    def batch_prepare(self, histories: list[ObservationStack], rows: list[int]) -> tuple[torch.Tensor, torch.Tensor | None, Callable[[torch.Tensor], torch.Tensor]]:
        """`prepare` for the batch's live `rows`: (z1 [R, D1], tokens [R, Dc] | None, the score of candidates
        [R, N, H, A] -> [R, N]); the energy-landscape probe scores its candidates with it too."""
        if self.goals_z1 is None:
            raise RuntimeError("call reset_batch(goals, seeds) before planning")
        z1 = torch.cat([self.model.encode(history.batch(self.device)) for history in histories])  # [R, D1], per row
        token, score_fn = self.batch_scorer(z1, rows)
        weight = self.cfg.objective.proposal_weight if self.uses_proposal and token is not None else 0.0

        def score(actions: torch.Tensor) -> torch.Tensor:  # [R, N, H, A] -> [R, N], as one batch of R*N rows
            r, n = actions.shape[:2]
            token_n = token.repeat_interleave(n, 0) if token is not None else None
            flat = actions.reshape(r * n, *actions.shape[2:])
            return self.rollout_score(z1.repeat_interleave(n, 0), token_n, flat, score_fn, weight).view(r, n)

        return z1, token, score

    def per_goal(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
        """`fn` of each episode's goal embedding on its own (`per_row`), as `reset` computes it: [B, ...]."""
        return per_row(fn, self.goals_z1)

    def batch_scorer(self, z1: torch.Tensor, rows: list[int]) -> tuple[torch.Tensor | None, RolloutScore]:
        """`scorer` for the live rows: (tokens [R, Dc] | None, the score of rollouts [R*N, H, D1], row-major)."""
        raise NotImplementedError

    def scorer(self, z1: torch.Tensor) -> tuple[torch.Tensor | None, RolloutScore]:
        """Return (conditioning token for level 1 [1, D] | None, the score of a rollout)."""
        raise NotImplementedError

    def objective(self, latents: torch.Tensor, goal: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return planning_objective(latents, goal, actions, self.cfg.objective)
