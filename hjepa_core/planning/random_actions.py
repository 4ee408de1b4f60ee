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

    def reset_batch(self, goals: list[ObservationStack], seeds: list[int]) -> None:
        """Several episodes at once, each with its own stream, seeded as `reset` seeds it."""
        self.rngs = [np.random.default_rng(seed) for seed in seeds]

    def act_batch(self, histories: list[ObservationStack], rows: list[int]) -> np.ndarray:
        return np.stack([self.rngs[r].uniform(-1.0, 1.0, self.action_dim).astype(np.float32) for r in rows])
