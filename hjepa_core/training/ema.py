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
    """Eq. 8 (corrected): θ_target ← m θ_target + (1 − m) θ_online for every parameter; buffers are copied.

    Written as θ_target + (1 − m)(θ_online − θ_target), one foreach lerp over all parameters: a loop of
    per-tensor updates costs more in dispatch than in arithmetic at these model sizes."""
    targets, onlines = list(target.parameters()), [p.detach() for p in online.parameters()]
    if len(targets) != len(onlines):
        raise ValueError(f"ema_update: {len(targets)} target parameters for {len(onlines)} online ones")
    if targets:
        torch._foreach_lerp_(targets, onlines, 1.0 - momentum)
    target_buffers, online_buffers = list(target.buffers()), list(online.buffers())
    if len(target_buffers) != len(online_buffers):
        raise ValueError(f"ema_update: {len(target_buffers)} target buffers for {len(online_buffers)} online ones")
    if target_buffers:
        torch._foreach_copy_(target_buffers, online_buffers)
