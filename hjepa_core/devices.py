"""Where a stage's tensors live. Training and loading a checkpoint for evaluation follow one rule:
`auto` means CUDA when present, else CPU, and asking for CUDA on a machine without it fails at
once rather than in the first forward pass."""

from __future__ import annotations

import torch


def resolve_device(requested: str, field: str = "device") -> torch.device:
    """The torch device for a config's `device` value; `field` names that value in the error."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if requested == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"{field}='cuda' but no CUDA device is available")
    return torch.device(requested)
