"""What a learned planner may see: a read-only stack of the last k observations, nothing else.

A learned planner is handed `ObservationStack`s (the current history and the goal observation) and never an
env, so its code path has no way to reach simulator state. Only the observation keys the env emits for the
model (`pixels`, `proprio`, `state` in state mode) pass through.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

OBSERVATION_KEYS: tuple[str, ...] = ("pixels", "state", "proprio")


@dataclass(frozen=True)
class ObservationStack:
    """k consecutive observations, oldest first: each array is [k, ...] and read-only."""

    arrays: Mapping[str, np.ndarray]

    @classmethod
    def from_frames(cls, frames: list[Mapping[str, np.ndarray]]) -> ObservationStack:
        if not frames:
            raise ValueError("an observation stack needs at least one frame")
        keys = [k for k in OBSERVATION_KEYS if k in frames[0]]
        arrays = {}
        for key in keys:
            stacked = np.stack([np.asarray(f[key]) for f in frames])
            stacked.flags.writeable = False
            arrays[key] = stacked
        return cls(arrays)

    @classmethod
    def repeat(cls, frame: Mapping[str, np.ndarray], k: int) -> ObservationStack:
        """A static observation (the goal) as a k-stack, as the model's encoder expects."""
        return cls.from_frames([frame] * k)

    @property
    def frames(self) -> int:
        return len(next(iter(self.arrays.values())))

    def batch(self, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
        """The model's input: each array as a [1, k, ...] tensor (pixels stay uint8)."""
        return {k: torch.from_numpy(np.array(v)).unsqueeze(0).to(device) for k, v in self.arrays.items()}

