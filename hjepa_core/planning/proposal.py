"""Proposal-only planner: the action proposal alone, no CEM and no energy (an ablation of the planners).

It acts pi(z¹_t, c¹) with the flat planner's token, the final goal (`hjepa_core.models.proposal`). Nothing
is rolled out or scored, so the world model contributes only its encoder. Beside the flat and hierarchical
planners, which plan around the same proposal, it answers what planning in the world model adds to the
cloned policy (docs/results.md#hierarchy-upper-bound, #planning-over-the-proposal). It scores no energy, so an evaluation runs no energy-landscape
probe for it (`scores_energy`): the model's energy is the flat planner's probe.
"""

from __future__ import annotations

import numpy as np
import torch

from hjepa_core.planning.flat import FlatPlanner
from hjepa_core.planning.latent import per_row
from hjepa_core.planning.observations import ObservationStack


class ProposalPlanner(FlatPlanner):
    name = "proposal"
    scores_energy = False

    def __init__(self, cfg, model) -> None:
        if getattr(model, "action_proposal", None) is None:
            raise ValueError(
                "planner.kind='proposal' acts the model's action proposal, and this checkpoint has none: it was "
                "trained with model.action_proposal off or train.proposal.steps 0, or it is a periodic checkpoint "
                "(the proposal is fitted after the last step only), or its run stopped collapsed"
            )
        super().__init__(cfg, model)

    @torch.inference_mode()
    def act(self, history: ObservationStack) -> np.ndarray:
        z1, token, _ = self.prepare(history)
        return self.model.propose_action(z1, token)[0].cpu().numpy().astype(np.float32)

    @torch.inference_mode()
    def act_batch(self, histories: list[ObservationStack], rows: list[int]) -> np.ndarray:
        z1 = torch.cat([self.model.encode(history.batch(self.device)) for history in histories])
        return per_row(self.model.propose_action, z1, self.tokens[rows]).cpu().numpy().astype(np.float32)
