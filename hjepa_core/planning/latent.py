"""What the learned planners share: a world model, a CEM, observations only, and one score.

A learned planner is built from a model and its config, never from an env. It receives the goal
observation at `reset` and the last k observations at `act`, both as read-only `ObservationStack`s, so no
code path leads from it to simulator state (a planner that reads simulator state leaks the answer into the
evaluation, a failure seen in peer projects).

The world model is anything with the planning interface of `hjepa_core.models` (`HJEPA`):
`levels`, `strides`, `latent_dims`, `action_dim`, `frame_stack`, `encode`, `encode_goal`, `lift`,
`rollout`, `propose_subgoal`, and optionally `action_proposal` / `propose_action` / `proposal_rollout`.

A planner says only what it aims at (`targets`: the flat planner the final goal, the hierarchical one its
sub-goals); how candidates are scored toward those targets is `hjepa_core.planning.objective.plan_score`,
for every planner alike.

With an action proposal (the paper's "short action proposal", `hjepa_core.models.proposal`) and
`planner.use_proposal` (the default; off, CEM plans on the energy alone, as the paper's planner does), CEM plans
around it: each step starts from the proposal rolled out in the model (`CEMConfig.proposal_start`), and
each candidate pays `ObjectiveConfig.proposal_weight` times its squared distance from what the proposal
would do at the candidate's own predicted states.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.devices import resolve_device
from hjepa_core.planning.cem import CEM, BatchCEM
from hjepa_core.planning.objective import PlanTargets, plan_score
from hjepa_core.planning.observations import ObservationStack

CandidateScore = Callable[[torch.Tensor], torch.Tensor]
"""Candidates [R, N, H, A] (N per episode row) -> J [R, N] (higher is better)."""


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


@dataclass(frozen=True)
class Step:
    """One planning step: the first action(s) and the level-2 sub-goal(s) handed to level 1, if any."""

    action: np.ndarray  # [A], or [R, A] for a batch's live rows
    subgoal: torch.Tensor | None  # s² [1, D2], or [R, D2]


def placed_device(cfg: PlannerConfig, model: Any) -> torch.device:
    """Where a learned planner runs (`planner.device`), which must be where the model lives."""
    device = planner_device(cfg.device, model)
    if model_device(model) != device:
        raise ValueError(f"planner.device={cfg.device!r} resolves to {device}, the model is on {model_device(model)}")
    return device


def encode_rows(model: Any, stacks: list[ObservationStack], device: torch.device, goal: bool = False) -> torch.Tensor:
    """Each stack's latent [R, D1], one at a time (`per_row`'s reason); goals by the target encoder, as training
    embeds them."""
    encode = model.encode_goal if goal else model.encode
    return torch.cat([encode(stack.batch(device)) for stack in stacks])


def live(rows: list[int] | None) -> list[int] | slice:
    """Index of the batch's live `rows`; None is the single episode of `reset`."""
    return slice(None) if rows is None else rows


class LatentPlanner:
    """Base of the learned planners: subclasses say what CEM aims at (`targets`), `plan_score` scores it.

    One episode (`reset` / `act`) is a batch of one row; several (`reset_batch` / `act_batch`, from
    `hjepa_core.evaluation.episode.run_batch`) plan row b as `reset` / `act` plan episode b alone, each with
    its own seeded CEM stream (`BatchCEM`)."""

    reads_state = False
    scores_energy = True  # CEM maximises the energy (Eq. 14): what the energy-landscape probe measures

    def __init__(self, cfg: PlannerConfig, model: Any) -> None:
        self.cfg = cfg
        self.model = model
        self.device = placed_device(cfg, model)
        self.cem = CEM(cfg.cem, model.action_dim, self.device)
        self.batch_cem = BatchCEM(cfg.cem, model.action_dim, self.device)
        self.goals_z1: torch.Tensor | None = None  # the episodes' goal embeddings [B, D1] (B = 1 after `reset`)

    @property
    def frame_stack(self) -> int:
        return self.model.frame_stack

    @property
    def uses_proposal(self) -> bool:
        """Whether CEM plans around the model's action proposal (`planner.use_proposal`, models with a fitted one)."""
        return self.cfg.use_proposal and getattr(self.model, "action_proposal", None) is not None

    @torch.inference_mode()
    def reset(self, goal: ObservationStack, seed: int) -> None:
        """A new episode: embed the goal once (Algorithm 1 line 2; it does not move), reseed CEM."""
        self.start_episodes([goal])
        self.cem.reset(seed)

    @torch.inference_mode()
    def reset_batch(self, goals: list[ObservationStack], seeds: list[int]) -> None:
        """New episodes, one per goal, each embedded as `reset` embeds it; each row's CEM reseeded."""
        self.start_episodes(goals)
        self.batch_cem.reset(seeds)

    def start_episodes(self, goals: list[ObservationStack]) -> None:
        """Embed each episode's goal; subclasses add what else they derive from it once per episode."""
        self.goals_z1 = encode_rows(self.model, goals, self.device, goal=True)

    def targets(self, z1: torch.Tensor, rows: list[int] | None = None) -> PlanTargets:
        """What CEM aims at from z1 [R, D1], for the batch's live `rows` (None: the episode of `reset`)."""
        raise NotImplementedError

    def encode(self, histories: list[ObservationStack]) -> torch.Tensor:
        """z¹_t of each history [R, D1] (Algorithm 1 line 1)."""
        if self.goals_z1 is None:
            raise RuntimeError("call reset(goal, seed) or reset_batch(goals, seeds) before planning")
        return encode_rows(self.model, histories, self.device)

    def candidate_score(self, targets: PlanTargets) -> CandidateScore:
        """`plan_score` of candidates [R, N, H, A] toward each row's targets -> [R, N], as one batch of R*N rows."""
        weight = self.cfg.objective.proposal_weight if self.uses_proposal and targets.token is not None else 0.0

        def score(actions: torch.Tensor) -> torch.Tensor:
            r, n = actions.shape[:2]
            flat = actions.reshape(r * n, *actions.shape[2:])
            return plan_score(self.model, targets.per_candidate(n), flat, self.cfg.objective, weight).view(r, n)

        return score

    @torch.inference_mode()
    def scorer(self, histories: list[ObservationStack], rows: list[int] | None = None) -> CandidateScore:
        """The function CEM maximises from these histories; the energy-landscape probe scores its candidates with it."""
        return self.candidate_score(self.targets(self.encode(histories), rows))

    def proposal_start(self, targets: PlanTargets) -> torch.Tensor | None:
        """Each row's action proposal rolled out in the model [R, H, A], where CEM starts from it."""
        if not (self.uses_proposal and targets.token is not None and self.cfg.cem.proposal_start):
            return None
        horizon = self.cfg.cem.horizon
        return per_row(lambda z, c: self.model.proposal_rollout(z, c, horizon), targets.z1, targets.token)

    @torch.inference_mode()
    def step(self, history: ObservationStack) -> Step:
        """Algorithm 1 for one episode: its targets, CEM over level-1 sequences, the best one's first action."""
        targets = self.targets(self.encode([history]))
        score, start = self.candidate_score(targets), self.proposal_start(targets)
        best = self.cem.plan(lambda actions: score(actions[None])[0], None if start is None else start[0])
        return Step(best[0].cpu().numpy().astype(np.float32), targets.subgoal)

    def act(self, history: ObservationStack) -> np.ndarray:
        return self.step(history).action

    @torch.inference_mode()
    def step_batch(self, histories: list[ObservationStack], rows: list[int]) -> Step:
        """`step` for each live episode `rows` (indices into the batch), from its history: actions [R, A]."""
        targets = self.targets(self.encode(histories), rows)
        best = self.batch_cem.plan(self.candidate_score(targets), rows, self.proposal_start(targets))
        return Step(best[:, 0].cpu().numpy().astype(np.float32), targets.subgoal)

    def act_batch(self, histories: list[ObservationStack], rows: list[int]) -> np.ndarray:
        return self.step_batch(histories, rows).action
