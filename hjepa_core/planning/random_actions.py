"""Uniformly random actions: the floor every planner must beat. Reads nothing, goal included."""

from __future__ import annotations

import numpy as np

from hjepa_core.planning.observations import ObservationStack


class RandomPlanner:
    name = "random"
    reads_state = False

    def __init__(self, action_dim: int, frame_stack: int = 1) -> None:
        self.action_dim = action_dim
        self.frame_stack = frame_stack
        self.rng = np.random.default_rng(0)

    def reset(self, goal: ObservationStack, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, history: ObservationStack) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)
