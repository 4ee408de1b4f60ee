"""One training batch -> the Eq. 12 loss and its parts.

For a window starting at t (batch contract of `hjepa_core.data.windows`; the k-stack at t+j is segment
indices j … j+k-1), with R the rollout horizon and K the stride:

- Online f¹ encodes the stacks at t … t+T-1 (T = `teacher_forcing_steps` <= R); the EMA target
  encodes t+1 … t+R, the stride targets (t+K, t+K²) and the hindsight goal.
- Level 1, teacher forcing: g¹(z_{t+j}, a_{t+j}, c¹) -> sg(z̄_{t+j+1}) for j < T (Eq. 9).
- Level 1, multi-step: g¹ rolled out from z_t on its own predictions for R steps against
  sg(z̄_{t+1…t+R}) (the V-JEPA 2-AC / jepa-wms rollout loss, next to teacher forcing).
- Sub-goal token c¹ (hindsight, `subgoal_token`): by default the target level-2 latent of the
  hindsight goal f̄²(z̄_g), g ≥ t+K, for a hierarchical model (z̄_g itself for a one-level one), the
  way level 2 is trained; `stride_target` uses f̄²(z̄_{t+K}), the sub-goal a perfect level 2 would
  propose. (In 1000-step nano probes the two gave the same held-out errors.) `goal_dropout` of the
  samples get the null token.
- Level ℓ ≥ 2: g^(ℓ)(f^(ℓ)(z_t), f̄^(ℓ)(z̄_g)) -> sg(f̄^(ℓ)(z̄_{t+K^(ℓ-1)})) (Eq. 7 with hindsight goals,
  g at or beyond t+K^(ℓ-1) on the same trajectory).
- Level 2 with latent macro-actions (`ModelConfig.macro_action_dim`): g²(f²(z_t), u) rolled out over
  `macro_rollout_steps` macro-actions (as many as the window holds) u_j = E(a_{t+jK … t+(j+1)K-1}) against sg(f̄²(z̄_{t+jK})), j = 1 …
  (Eq. 9 at level 2, weight `lambda_macro`; the encoder E learns inside the same loss).
- Inverse dynamics (auxiliary, `lambda_idm`): a_t inferred from (z_t, sg(z̄_{t+1})), so that the
  encoder represents what the actions change. (Before proprio was standardised, g¹ extrapolated the
  motion visible in the frame stack and ignored its actions — rollouts with shuffled actions were as
  accurate as with the true ones — which leaves a planner nothing to choose between; watch the
  logged `action_sensitivity`.)
- Variance and covariance (Eq. 10, 11) on each level's online latents of every encoded stack.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from hjepa_core.configs.train import TrainConfig
from hjepa_core.training.losses import covariance_loss, inverse_dynamics_loss, prediction_loss, total_loss, variance_loss
from hjepa_core.models.hjepa import HJEPA

GOAL_PREFIX = "goal_"


@dataclass
class BatchLosses:
    loss: Tensor  # Eq. 12, to backpropagate
    terms: dict[str, Tensor] = field(default_factory=dict)  # detached scalars for logging
    latents: dict[int, Tensor] = field(default_factory=dict)  # online latents per level [N, D_ℓ], detached
    # sensitivity probes, name -> (prediction as a function of one input, that input), all else fixed:
    # "goal": the top level's prediction and its goal; "action": level 1's rollout and its actions;
    # "macro": level 2's macro rollout and its macro-actions
    probes: dict[str, tuple[Callable[[Tensor], Tensor], Tensor]] = field(default_factory=dict)


def observation_key(model: HJEPA) -> str:
    return "pixels" if model.obs_mode == "pixels" else "state"


def stacks_at(batch: dict[str, Tensor], key: str, positions: list[int], k: int) -> dict[str, Tensor]:
    """The k-stacks at t+j for j in `positions`, flattened: {key: [B·P, k, ...], proprio: [B·P, k, 7]}.
    Gathered before `prepare`, so the copy moves uint8 frames, not floats."""
    index = torch.tensor(positions)[:, None] + torch.arange(k)  # [P, k] segment indices
    return {name: batch[name][:, index].flatten(0, 1) for name in (key, "proprio")}


def compute_losses(model: HJEPA, batch: dict[str, Tensor], cfg: TrainConfig) -> BatchLosses:
    k, horizon, levels = model.frame_stack, cfg.rollout_horizon, model.levels
    teacher_steps = min(cfg.teacher_forcing_steps, horizon)
    key = observation_key(model)
    b = batch["actions"].shape[0]
    d1 = model.latent_dims[0]

    window = batch["actions"].shape[1] - k  # R: the window reaches t+R
    macro_steps = min(cfg.macro_rollout_steps, window // model.strides[0]) if model.has_macro_actions else 0
    macro_positions = [j * model.strides[0] for j in range(1, macro_steps + 1)]

    # encoders: online at t … t+T-1, EMA target at t+1 … t+R, the strides and the macro steps, the hindsight goal
    online_positions = list(range(teacher_steps))
    target_positions = sorted(set(range(1, horizon + 1)) | set(model.strides) | set(macro_positions))
    z = model.encoder(stacks_at(batch, key, online_positions, k)).view(b, teacher_steps, d1)
    with torch.no_grad():
        encoded = model.target_encoder(stacks_at(batch, key, target_positions, k)).view(b, -1, d1)
        target = {j: encoded[:, i] for i, j in enumerate(target_positions)}
        goal1 = model.target_encoder({key: batch[GOAL_PREFIX + key], "proprio": batch[GOAL_PREFIX + "proprio"]})
        source = target[model.strides[0]] if cfg.subgoal_token == "stride_target" and levels >= 2 else goal1
        subgoal = model.lift(source, 2, target=True) if levels >= 2 else goal1
    keep = torch.rand(b, device=z.device) >= cfg.goal_dropout
    actions = batch["actions"][:, k - 1 : k - 1 + horizon]  # a_{t+j}, j < R
    next_targets = torch.stack([target[j + 1] for j in range(horizon)], dim=1)  # [B, R, D1]

    # level 1: one-step teacher forcing and the multi-step rollout, both toward the sub-goal token
    teacher = model.rollout(
        z.flatten(0, 1),
        actions[:, :teacher_steps].flatten(0, 1)[:, None],
        subgoal.repeat_interleave(teacher_steps, dim=0),
        keep.repeat_interleave(teacher_steps, dim=0),
    )[:, 0]
    rollout = model.rollout(z[:, 0], actions, subgoal, keep)
    beta = cfg.smooth_l1_beta
    terms = {
        "pred_l1": prediction_loss(teacher, next_targets[:, :teacher_steps].flatten(0, 1), beta),
        "pred_l1_rollout": prediction_loss(rollout, next_targets, beta),
    }
    weights = [cfg.lambda_pred[0], cfg.lambda_rollout]
    if model.inverse_dynamics is not None:
        inferred = model.infer_action(z.flatten(0, 1), next_targets[:, :teacher_steps].flatten(0, 1))
        terms["idm"] = inverse_dynamics_loss(inferred, actions[:, :teacher_steps].flatten(0, 1))
        weights.append(cfg.lambda_idm)

    # levels >= 2: one coarse step toward the hindsight goal (Eq. 7)
    latents = {1: z.flatten(0, 1)}
    z_now, first_action = z[:, 0].detach(), actions[:, :1]
    probes = {
        "goal": (lambda g: model.rollout(z_now, first_action, g)[:, 0], subgoal),
        "action": (lambda a: model.rollout(z_now, a, subgoal), actions),
    }
    for level in range(2, levels + 1):
        latents[level] = model.lifts[level - 2](latents[level - 1])
        with torch.no_grad():
            goal = model.lift(goal1, level, target=True)
            level_target = model.lift(target[model.strides[level - 2]], level, target=True)
        now = latents[level].view(b, teacher_steps, -1)[:, 0]
        terms[f"pred_l{level}"] = prediction_loss(model.propose_subgoal(now, goal, level), level_target, beta)
        weights.append(cfg.lambda_pred[level - 1])
        probes["goal"] = (lambda g, z_l=now.detach(), lv=level: model.propose_subgoal(z_l, g, lv), goal)

    # level 2 with latent macro-actions: the macro rollout from f²(z_t) over H2 chunks of K actions,
    # against the target level-2 latents at t+K … t+H2·K (Eq. 9)
    if macro_steps:
        stride = model.strides[0]
        chunks = batch["actions"][:, k - 1 : k - 1 + macro_steps * stride].reshape(b, macro_steps, stride, -1)
        macro = model.encode_macro_actions(chunks)
        z2_now = latents[2].view(b, teacher_steps, -1)[:, 0]
        with torch.no_grad():
            macro_targets = model.lift(torch.stack([target[j] for j in macro_positions], dim=1), 2, target=True)
        terms["pred_l2_macro"] = prediction_loss(model.macro_rollout(z2_now, macro), macro_targets, beta)
        weights.append(cfg.lambda_macro)
        probes["macro"] = (lambda u, z_l=z2_now.detach(): model.macro_rollout(z_l, u), macro.detach())

    # Eq. 10-12 (the variance term is computed and logged under no_var_reg too, with weight 0)
    variance = sum(variance_loss(zl, cfg.var_gamma, cfg.var_eps) for zl in latents.values())
    covariance = sum(covariance_loss(zl) for zl in latents.values())
    lambda_var = 0.0 if model.ablations.no_var_reg else cfg.lambda_var
    loss = total_loss(list(terms.values()), weights, variance, lambda_var, covariance, cfg.lambda_cov)
    terms.update(var=variance, cov=covariance, loss=loss)
    return BatchLosses(
        loss=loss,
        terms={name: t.detach() for name, t in terms.items()},
        latents={level: zl.detach() for level, zl in latents.items()},
        probes=probes,
    )
