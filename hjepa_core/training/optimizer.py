"""The training step's AdamW and gradient clipping, built for small models.

At the CPU presets a step updates about a hundred small tensors. A per-tensor Python loop (AdamW's
default off CUDA, `clip_grad_norm_`'s too) then costs more than the arithmetic, so the step uses
AdamW's fused kernel and foreach clipping: the same update rule in fewer dispatches.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from hjepa_core.configs.train import TrainConfig

# AdamW's implementation flags; a loaded optimizer state carries the flags it was saved with
# (a checkpoint written before this module had none), so they are applied again after loading
IMPLEMENTATION = {"fused": True, "foreach": None}


def build_optimizer(params: Sequence[Tensor], cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over `params` with the config's lr, betas and weight decay (Table VII), fused."""
    return torch.optim.AdamW(list(params), lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay,
                             **IMPLEMENTATION)


def load_optimizer_state(optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """Restore a saved optimizer state (moments, step counts, hyperparameters), keeping the fused kernel."""
    optimizer.load_state_dict(state)
    for group in optimizer.param_groups:
        group.update(IMPLEMENTATION)


def clip_gradients(params: Sequence[Tensor], max_norm: float) -> Tensor:
    """Scale the gradients of `params` so their joint L2 norm is at most `max_norm` (one foreach pass)."""
    return torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)
