"""Level-2 planning (`planner.level2: plan`): CEM over macro-action sequences, the sub-goal it reaches first.

HWM's answer to a regressed sub-goal (Zhang et al., arXiv 2604.03208; `hjepa_core.models.macro_actions`):
instead of predicting one sub-goal from the current and goal latents (Eq. 7), level 2 searches for a sequence
of macro-actions that its action-conditioned predictor rolls toward the goal, and level 1 is handed the first
state of the best rollout, z²_{t+K}: a state the model predicts it can reach on the way to the goal.

Each candidate is H macro-actions (`level2_plan.cem.horizon`), and each macro-action is proposed as one
primitive action held for K env steps, clipped to the action box and norm bound as level 1's are. Its chunk
of K actions is encoded by the action encoder (u = E(a, ..., a)), rolled out by g² from z²_t = f²(z¹_t) and
scored by J² (`hjepa_core.planning.objective.level2_score`). Holding one action per macro-action keeps
every candidate a motion the robot can make and the data's chunks resemble; sampling the latent u directly would reach macro-actions no chunk encodes,
which the predictor has never seen and CEM would exploit.

Level 2 replans at every step, from the previous step's final sampling mean (unshifted: one env step is a
fraction of a macro-action).
"""

from __future__ import annotations

import torch

from hjepa_core.configs.planner import Level2PlanConfig, ObjectiveConfig
from hjepa_core.planning.cem import CEM, BatchCEM
from hjepa_core.planning.latent import per_row
from hjepa_core.planning.objective import level2_score


class Level2Planner:
    """Plans macro-actions at level 2 for a model with latent macro-actions (`HJEPA.has_macro_actions`)."""

    def __init__(self, cfg: Level2PlanConfig, objective: ObjectiveConfig, model, device: torch.device) -> None:
        if not getattr(model, "has_macro_actions", False):
            raise ValueError(
                "planner.level2='plan' searches level 2's macro-actions, and this model has none (it was built "
                "with model.macro_action_dim 0, or before level 2 had them); use planner.level2='predict'"
            )
        self.cfg = cfg
        self.objective = objective
        self.model = model
        self.stride = model.strides[0]
        self.cem = CEM(cfg.cem, model.action_dim, device)
        self.start: torch.Tensor | None = None
        self.batch_cem = BatchCEM(cfg.cem, model.action_dim, device)  # `reset_batch` / `plan_batch`
        self.planned_batch = False  # whether the batch has planned once (then each row starts from its last mean)

    def reset(self, seed: int) -> None:
        self.cem.reset(seed)
        self.start = None

    def chunk_energy(self, z2: torch.Tensor, goal2: torch.Tensor, chunks: torch.Tensor) -> torch.Tensor:
        """-J² of macro-action sequences given as chunks of primitive actions [N, H, K, A], from z2 [1, D2]
        toward goal2 [1, D2] (or one per candidate, [N, D2]) -> [N] (lower is better). The energy-landscape probe scores with it too."""
        macro = self.model.encode_macro_actions(chunks)
        rollout = self.model.macro_rollout(z2.expand(chunks.shape[0], -1), macro)
        return -level2_score(rollout, goal2, self.cfg, self.objective)

    def held(self, actions: torch.Tensor) -> torch.Tensor:
        """Macro-actions as held primitive actions [N, H, A] -> their chunks [N, H, K, A]."""
        return actions[:, :, None].expand(-1, -1, self.stride, -1)

    @torch.inference_mode()
    def best_plan(self, z2: torch.Tensor, goal2: torch.Tensor) -> torch.Tensor:
        """Level-2 CEM from z2 [1, D2] toward goal2 [1, D2]: the best sequence of macro-actions, each as the
        primitive action held for K steps [H, A]; the next call starts from this one's final mean."""
        score = lambda actions: -self.chunk_energy(z2, goal2, self.held(actions))  # noqa: E731
        best = self.cem.plan(score, self.start, carried=self.cem.final_elites)
        self.start = self.cem.final_mean
        return best

    @torch.inference_mode()
    def plan(self, z2: torch.Tensor, goal2: torch.Tensor) -> torch.Tensor:
        """The sub-goal for level 1: the first predicted state of the best macro-action sequence [1, D2]."""
        best = self.best_plan(z2, goal2)
        steps = min(self.cfg.subgoal_step, self.cfg.cem.horizon)
        macro = self.model.encode_macro_actions(self.held(best[None, :steps]))
        return self.model.macro_rollout(z2, macro)[:, -1]

    def reset_batch(self, seeds: list[int]) -> None:
        self.batch_cem.reset(seeds)
        self.planned_batch = False

    @torch.inference_mode()
    def plan_batch(self, z2: torch.Tensor, goal2: torch.Tensor, rows: list[int]) -> torch.Tensor:
        """`plan` for the batch's live `rows`: z2, goal2 [R, D2] -> sub-goals [R, D2], each as `plan` finds it alone."""

        def score(actions: torch.Tensor) -> torch.Tensor:  # [R, N, H, A] -> [R, N]
            r, n = actions.shape[:2]
            flat = self.held(actions.reshape(r * n, *actions.shape[2:]))
            return -self.chunk_energy(z2.repeat_interleave(n, 0), goal2.repeat_interleave(n, 0), flat).view(r, n)

        start = self.batch_cem.final_mean[rows] if self.planned_batch else None
        best = self.batch_cem.plan(score, rows, start, carried=self.batch_cem.elites_of(rows))
        self.planned_batch = True
        steps = min(self.cfg.subgoal_step, self.cfg.cem.horizon)
        return per_row(lambda z, b: self.model.macro_rollout(z, self.model.encode_macro_actions(self.held(b)))[:, -1],
                       z2, best[:, :steps])
