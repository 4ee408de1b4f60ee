"""Proposal-only planner: the action proposal alone, no CEM and no energy (an ablation of the planners).

It acts pi(z¹_t, c¹) with the flat planner's token, the final goal (`hjepa_core.models.proposal`). Nothing
is rolled out or scored, so the world model contributes only its encoder. Beside the flat and hierarchical
planners, which plan around the same proposal, it answers what planning in the world model adds to the
cloned policy (docs/results.md#hierarchy-upper-bound, #planning-over-the-proposal). It scores no energy, so
an evaluation runs no energy-landscape probe for it (`scores_energy`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.planning.flat import final_goal_tokens
from hjepa_core.planning.latent import encode_rows, per_row, placed_device
from hjepa_core.planning.observations import ObservationStack


class ProposalPlanner:
    name = "proposal"
    reads_state = False
    scores_energy = False

    def __init__(self, cfg: PlannerConfig, model: Any) -> None:
        if getattr(model, "action_proposal", None) is None:
            raise ValueError(
                "planner.kind='proposal' acts the model's action proposal, and this checkpoint has none: it was "
                "trained with model.action_proposal off or train.proposal.steps 0, or it is a periodic checkpoint "
                "(the proposal is fitted after the last step only), or its run stopped collapsed"
            )
        self.cfg = cfg
        self.model = model
        self.device = placed_device(cfg, model)
        self.goals_z1: torch.Tensor | None = None  # the episodes' goal embeddings [B, D1]
        self.goal_tokens: torch.Tensor | None = None  # and their final-goal tokens [B, Dc]

    @property
    def frame_stack(self) -> int:
        return self.model.frame_stack

    def reset(self, goal: ObservationStack, seed: int) -> None:
        """A new episode (the proposal is deterministic: `seed` changes nothing)."""
        self.reset_batch([goal], [seed])

    @torch.inference_mode()
    def reset_batch(self, goals: list[ObservationStack], seeds: list[int]) -> None:
        self.goals_z1 = encode_rows(self.model, goals, self.device, goal=True)
        self.goal_tokens = final_goal_tokens(self.model, self.goals_z1)

    def act(self, history: ObservationStack) -> np.ndarray:
        return self.act_batch([history], [0])[0]

    @torch.inference_mode()
    def act_batch(self, histories: list[ObservationStack], rows: list[int]) -> np.ndarray:
        """The proposal's action [R, A] for each live episode `rows`, at its encoded history."""
        if self.goal_tokens is None:
            raise RuntimeError("call reset(goal, seed) or reset_batch(goals, seeds) before planning")
        z1 = encode_rows(self.model, histories, self.device)
        return per_row(self.model.propose_action, z1, self.goal_tokens[rows]).cpu().numpy().astype(np.float32)
