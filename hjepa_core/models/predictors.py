"""g^(ℓ): the latent predictors (paper Eq. 6 and 7, §IV-C).

One `Predictor` is a small transformer that advances a level's latent by one step of that level:
1 env step for g¹ (action-conditioned, Eq. 6), K^(ℓ-1) env steps for g^(ℓ≥2) (goal-conditioned and
action-free, Eq. 7). The latent is split into `latent_tokens` tokens, and so is the goal (level 1: the
sub-goal token c¹ from level 2; level ≥ 2: the goal embedding g). With `concat` goal fusion the goal
tokens join the sequence; with `attention` fusion (§XIII-A) every block cross-attends to them. A
missing goal (None) is a learned null token.

Conditioning c (§IV-C) enters through AdaLN: every block's LayerNorms are shifted, scaled and gated
from a conditioning vector, the sum of the action embedding (g¹; action-free levels use a learned
constant instead, as jepa-wms prefers AdaLN to concatenating actions) and the learned horizon
embedding of how many env steps the prediction spans (the paper's horizon token; it is what tells a
shared predictor which timescale it is asked for). The output is a residual update, layer-normalised
like every latent: z' = LN(z + Δ).

Attention over a single key is exactly its value projection (softmax over one score is 1). Where a
sequence or a goal is always one token long (the CPU presets use one latent token), the attention
is built as that linear map alone (value and output projections composed), without query/key
weights that could never affect the output; this keeps the parameter count honest and the CPU
rollouts within the planner's budget.

A `Predictor` can serve several levels (the `shared_predictor` ablation: one trunk for every
timescale); each level it serves has its own `LevelAdapter` for its latent and goal sizes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hjepa_core.models.encoders import latent_norm, mlp

INIT_STD = 0.02  # learned tokens and positions start small


@dataclass(frozen=True)
class LevelSpec:
    """What a predictor needs to know about one level it serves."""

    level: int
    latent_dim: int
    goal_dim: int | None  # None: this level's predictions take no goal (no_goal_token at level 1)
    goal_optional: bool  # a missing goal (None) is allowed and becomes the learned null token
    action_dim: int | None  # None: action-free (levels >= 2, Eq. 7)
    horizon_steps: int  # env steps one prediction spans


class SelfAttention(nn.Module):
    """Multi-head self-attention. `single_key`: the sequence is always one token long, so attention
    is the value projection followed by the output projection, two linear maps built as one."""

    def __init__(self, dim: int, heads: int, single_key: bool = False) -> None:
        super().__init__()
        self.heads = heads
        self.single_key = single_key
        if not single_key:
            self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        if self.single_key:
            return self.out(x)
        n, t, d = x.shape
        q, k, v = self.qkv(x).view(n, t, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        return self.out(F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(n, t, d))


class CrossAttention(nn.Module):
    """Tokens attend to a fixed memory (the goal tokens). `prepare` computes what depends on the
    memory alone once per rollout: its keys and values, or, for a one-token memory, the output
    itself. `single_key`: the memory is always one token, so attention is the memory's value and
    output projections, built as one linear map, and no query weights exist."""

    def __init__(self, dim: int, heads: int, single_key: bool = False) -> None:
        super().__init__()
        self.heads = heads
        self.single_key = single_key
        if not single_key:
            self.norm = nn.LayerNorm(dim)
            self.q = nn.Linear(dim, dim)
            self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def prepare(self, memory: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        n, m, d = memory.shape
        if self.single_key:
            return self.out(memory)
        if m == 1:  # one key (the null goal): every query receives its value
            return self.out(self.kv(memory)[..., d:])
        k, v = self.kv(memory).view(n, m, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        return k, v

    def forward(self, x: Tensor, prepared: Tensor | tuple[Tensor, Tensor]) -> Tensor:
        if isinstance(prepared, Tensor):
            return prepared
        n, t, d = x.shape
        q = self.q(self.norm(x)).view(n, t, self.heads, d // self.heads).transpose(1, 2)
        return self.out(F.scaled_dot_product_attention(q, *prepared).transpose(1, 2).reshape(n, t, d))


class PredictorBlock(nn.Module):
    """Pre-norm transformer block with AdaLN conditioning (DiT-style shift/scale/gate)."""

    MODULATIONS = 6  # shift, scale, gate for the attention and the MLP branch

    def __init__(
        self, dim: int, heads: int, mlp_ratio: float, cross_attention: bool, single_token: bool, single_goal: bool
    ) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(dim, elementwise_affine=False)
        self.attn = SelfAttention(dim, heads, single_key=single_token)
        self.cross = CrossAttention(dim, heads, single_key=single_goal) if cross_attention else None
        self.norm_mlp = nn.LayerNorm(dim, elementwise_affine=False)
        self.mlp = mlp(dim, int(dim * mlp_ratio), dim)
        self.modulation = nn.Linear(dim, self.MODULATIONS * dim)
        # which of the six modulations are centred on 1 (the scales and gates), added once per rollout
        centre = torch.tensor([0.0, 1.0, 1.0, 0.0, 1.0, 1.0]).repeat_interleave(dim)
        self.register_buffer("centre", centre, persistent=False)

    def modulate(self, cond: Tensor) -> Tensor:
        """cond [..., d] -> [..., 6d]: shift, 1 + scale, 1 + gate for the attention and the MLP branch.
        Gates and scales are centred on 1 so an untrained block passes both branches through."""
        return self.modulation(cond) + self.centre

    def forward(self, x: Tensor, modulation: Tensor, memory: Tensor | tuple[Tensor, Tensor] | None) -> Tensor:
        """x [N, T, d]; modulation [N, 6d] (this block's `modulate(cond)`, computed ahead);
        memory: the cross-attention's `prepare`d goal, or None. addcmul fuses each modulation's multiply
        and add: at these widths a block's time is dispatch, so fewer ops is faster, forward and backward."""
        shift_a, scale_a, gate_a, shift_m, scale_m, gate_m = modulation[:, None].chunk(self.MODULATIONS, dim=-1)
        x = torch.addcmul(x, gate_a, self.attn(torch.addcmul(shift_a, self.norm_attn(x), scale_a)))
        if self.cross is not None and memory is not None:
            x = x + self.cross(x, memory)
        return torch.addcmul(x, gate_m, self.mlp(torch.addcmul(shift_m, self.norm_mlp(x), scale_m)))


class LevelAdapter(nn.Module):
    """One level's entry into and exit from a predictor's token space."""

    def __init__(self, spec: LevelSpec, tokens: int, width: int) -> None:
        super().__init__()
        self.spec = spec
        self.tokens = tokens
        self.latent_in = nn.Linear(spec.latent_dim // tokens, width)
        self.latent_position = nn.Parameter(torch.randn(1, tokens, width) * INIT_STD)
        self.latent_out = nn.Linear(width, spec.latent_dim // tokens)
        self.out_norm = latent_norm(spec.latent_dim)
        if spec.goal_dim is not None:
            self.goal_in = nn.Linear(spec.goal_dim // tokens, width)
            self.goal_position = nn.Parameter(torch.randn(1, tokens, width) * INIT_STD)
        if spec.goal_dim is not None and spec.goal_optional:
            self.null_goal = nn.Parameter(torch.randn(1, 1, width) * INIT_STD)

    def latent_tokens(self, z: Tensor) -> Tensor:
        return self.latent_in(z.reshape(z.shape[0], self.tokens, -1)) + self.latent_position

    def goal_tokens(self, goal: Tensor | None, n: int, keep: Tensor | None) -> Tensor:
        """Goal [N, goal_dim] -> tokens [N, tokens, w]; None -> the null token [N, 1, w].
        `keep` (bool [N]) replaces the goals of False rows by the null token (goal dropout)."""
        if goal is None:
            if not self.spec.goal_optional:
                raise ValueError(f"goal: level {self.spec.level} predictions need a goal")
            return self.null_goal.expand(n, -1, -1)
        tokens = self.goal_in(goal.reshape(n, self.tokens, -1)) + self.goal_position
        if keep is not None:
            tokens = torch.where(keep[:, None, None], tokens, self.null_goal.expand_as(tokens))
        return tokens

    def update(self, z: Tensor, tokens: Tensor) -> Tensor:
        delta = self.latent_out(tokens[:, : self.tokens]).reshape(z.shape)
        return self.out_norm(z + delta)


@dataclass
class RolloutContext:
    """Everything that stays fixed along a rollout, computed once by `Predictor.prepare`."""

    level: int
    goal_tokens: Tensor | None  # [N, g, w] in the sequence (concat fusion), else None
    # per block, per step: [N, 6w] (H steps when action-conditioned, else one); split once per rollout,
    # since indexing the [N, H, 6w] tensor at every step makes backward build and sum H full-size zeros
    modulations: list[tuple[Tensor, ...]]
    memory: list[Tensor | tuple[Tensor, Tensor] | None]  # per block: prepared cross-attention goal


class Predictor(nn.Module):
    """g^(ℓ) for every level in `specs` (one level normally; all levels when shared)."""

    def __init__(
        self,
        specs: list[LevelSpec],
        width: int,
        depth: int,
        heads: int,
        mlp_ratio: float,
        latent_tokens: int,
        goal_fusion: str,
        horizon_embedding: bool,
    ) -> None:
        super().__init__()
        self.goal_fusion = goal_fusion
        self.adapters = nn.ModuleDict({str(s.level): LevelAdapter(s, latent_tokens, width) for s in specs})
        with_goal = [s.goal_dim is not None for s in specs]
        cross = goal_fusion == "attention" and any(with_goal)
        longest = latent_tokens * (2 if goal_fusion == "concat" and any(with_goal) else 1)  # self-attention length
        self.blocks = nn.ModuleList(
            PredictorBlock(width, heads, mlp_ratio, cross, single_token=longest == 1, single_goal=latent_tokens == 1)
            for _ in range(depth)
        )
        action_dims = {s.action_dim for s in specs if s.action_dim is not None}
        if len(action_dims) > 1:
            raise ValueError(f"action_dim: one predictor serves one action size, got {sorted(action_dims)}")
        self.action_embed = mlp(action_dims.pop(), width, width) if action_dims else None
        if any(s.action_dim is None for s in specs):
            self.no_action = nn.Parameter(torch.randn(1, 1, width) * INIT_STD)
        # one learned horizon embedding per timescale served, indexed by its span in env steps
        self.horizon_rows = {steps: row for row, steps in enumerate(sorted({s.horizon_steps for s in specs}))}
        self.horizon = nn.Embedding(len(self.horizon_rows), width) if horizon_embedding else None

    def prepare(
        self, level: int, n: int, goal: Tensor | None, actions: Tensor | None, goal_keep: Tensor | None = None
    ) -> RolloutContext:
        """Precompute a rollout's fixed parts: actions [N, H, A] (action-conditioned levels), goal
        [N, goal_dim] or None (ignored by a level built without a goal input)."""
        spec = self.adapters[str(level)].spec
        if spec.action_dim is not None:
            if actions is None:
                raise ValueError(f"actions: level {level} is action-conditioned")
            cond = self.action_embed(actions)
        else:
            cond = self.no_action.expand(n, 1, -1)
        if self.horizon is not None:
            cond = cond + self.horizon.weight[self.horizon_rows[spec.horizon_steps]]
        modulations = [block.modulate(cond).unbind(1) for block in self.blocks]

        goal_tokens = memory = None
        if spec.goal_dim is not None:
            tokens = self.adapters[str(level)].goal_tokens(goal, n, goal_keep)
            if self.goal_fusion == "concat":
                goal_tokens = tokens
            else:
                memory = tokens
        prepared = [None if b.cross is None or memory is None else b.cross.prepare(memory) for b in self.blocks]
        return RolloutContext(level, goal_tokens, modulations, prepared)

    def step(self, z: Tensor, ctx: RolloutContext, index: int = 0) -> Tensor:
        """One prediction z [N, D] -> z' [N, D], using step `index` of the prepared actions."""
        adapter = self.adapters[str(ctx.level)]
        x = adapter.latent_tokens(z)
        if ctx.goal_tokens is not None:
            x = torch.cat([x, ctx.goal_tokens], dim=1)
        for block, modulation, memory in zip(self.blocks, ctx.modulations, ctx.memory):
            x = block(x, modulation[min(index, len(modulation) - 1)], memory)
        return adapter.update(z, x)
