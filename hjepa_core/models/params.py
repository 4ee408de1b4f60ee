"""P, the parameter count of the scaling law (Eq. 15).

P counts the trainable online parameters of the instantiated model: the encoder f¹, the lifts
f^(ℓ), the predictors g^(ℓ) and the inverse-dynamics head, each parameter once (a shared predictor
counts once). The EMA target
copies are excluded (they are a running average of parameters already counted, not capacity), and so
are buffers. Counting builds the real modules on PyTorch's meta device, so even paper-scale presets
are counted in milliseconds without allocating their weights.
"""

from __future__ import annotations

import torch

from hjepa_core.configs.model import AblationConfig, ModelConfig
from hjepa_core.models.hjepa import HJEPA


def count_parameters(model: HJEPA) -> int:
    """Trainable online parameters of `model` (EMA targets excluded)."""
    return sum(p.numel() for p in model.online_parameters())


def parameter_count(config: ModelConfig, ablations: AblationConfig | None = None) -> int:
    """P of the model `config` describes, built on the meta device (no memory for weights)."""
    with torch.device("meta"):
        return count_parameters(HJEPA(config, ablations))
