"""Eq. 8: the exponential moving average that keeps the target encoders behind the online ones.

The paper prints θ⁽ℓ⁾ ← mθ⁽ℓ⁾ + (1 − m)θ⁽ℓ⁾, with the same symbol on both sides (a typo: as printed it
changes nothing). We implement the evident intent, the BYOL / I-JEPA update

    θ_target ← m · θ_target + (1 − m) · θ_online,

with m rising linearly from `ema_momentum` (Table VII: 0.996) to `ema_momentum_end` (1.0) over training.
"""

from __future__ import annotations

import torch
from torch import nn


def ema_momentum(step: int, total_steps: int, start: float, end: float) -> float:
    """The momentum m used after optimizer step `step` (0-based) of `total_steps`: linear start -> end."""
    if total_steps <= 1:
        return start
    progress = min(max(step / (total_steps - 1), 0.0), 1.0)
    return start + (end - start) * progress


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, momentum: float) -> None:
    """Eq. 8 (corrected): θ_target ← m θ_target + (1 − m) θ_online for every parameter; buffers are copied."""
    for t, o in zip(target.parameters(), online.parameters(), strict=True):
        t.mul_(momentum).add_(o.detach(), alpha=1.0 - momentum)
    for t, o in zip(target.buffers(), online.buffers(), strict=True):
        t.copy_(o)
