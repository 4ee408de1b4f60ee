"""Training windows: seeded, vectorised sampling of fixed-length segments plus a hindsight goal.

A window starting at time t of trajectory n, with frame stack k and horizon R, is the contiguous
segment of indices t-k+1 ... t+R (k+R steps). Batch contract (B windows):

    pixels         uint8   [B, k+R, H, W, 3]   frames t-k+1 ... t+R          (pixels mode)
    state          float32 [B, k+R, S]                                        (state mode)
    proprio        float32 [B, k+R, 7]
    actions        float32 [B, k+R, 4]         actions[:, k-1+j] = a_{t+j}, the action taken after
                                               observing t+j (so [:, :k-1] is the action history)
    goal_pixels    uint8   [B, k, H, W, 3]     the k-stack ending at goal index g  (pixels mode)
    goal_state     float32 [B, k, S]                                          (state mode)
    goal_proprio   float32 [B, k, 7]
    goal_offset    int64   [B]                 g - t

The k-stack at time t+j is segment indices j ... j+k-1, so the level-1 target (offset 1) and the
level-2 target (stride K) both lie inside the segment when R >= K.

Index rules. Frames before the trajectory start are never padded: t is drawn uniformly from
[k-1, min(T-1-R, T-K)] where T is the number of steps (actions) of a trajectory; the segment's
last index t+R <= T-1 has an action, and a goal at least K steps on exists. The trajectory is
uniform over the dataset, and the hindsight goal index g is uniform over [t+K, T] (T is the final
observation o_T, which has no action but is a valid goal), K = goal_min_offset.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch

from hjepa_core.data.dataset import TrajectoryDataset

DEFAULT_FRAME_STACK = 4  # Table VII
DEFAULT_HORIZON = 8  # Table VII, low-level horizon
DEFAULT_GOAL_MIN_OFFSET = 4  # Table VII, high-level stride K (4 or 8)
DEFAULT_BATCH_SIZE = 128  # Table VII
GOAL_PREFIX = "goal_"


class WindowSampler:
    """Draws batches of training windows from an in-memory TrajectoryDataset.

    Deterministic: the same dataset, settings and seed give the same batches. Holds its own
    np.random.Generator; `state_dict()`/`load_state_dict()` let a resumed training run continue
    the same stream. Iterating yields `sample(batch_size)` forever.
    """

    def __init__(
        self,
        dataset: TrajectoryDataset,
        frame_stack: int = DEFAULT_FRAME_STACK,
        horizon: int = DEFAULT_HORIZON,
        goal_min_offset: int = DEFAULT_GOAL_MIN_OFFSET,
        seed: int = 0,
        batch_size: int = DEFAULT_BATCH_SIZE,
    ) -> None:
        for name, value in [
            ("frame_stack", frame_stack),
            ("horizon", horizon),
            ("goal_min_offset", goal_min_offset),
            ("batch_size", batch_size),
        ]:
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        steps = dataset.episode_steps
        self.t_min = frame_stack - 1
        self.t_max = min(steps - 1 - horizon, steps - goal_min_offset)
        if self.t_max < self.t_min:
            raise ValueError(
                f"episode_steps={steps} is too short for frame_stack={frame_stack}, horizon={horizon} "
                f"and goal_min_offset={goal_min_offset}: need episode_steps >= "
                f"max(frame_stack + horizon, frame_stack - 1 + goal_min_offset)"
            )
        self.dataset = dataset
        self.frame_stack = frame_stack
        self.horizon = horizon
        self.goal_min_offset = goal_min_offset
        self.batch_size = batch_size
        self.rng = np.random.default_rng(seed)
        self._segment = np.arange(-frame_stack + 1, horizon + 1)  # offsets from t
        self._stack = np.arange(-frame_stack + 1, 1)  # offsets from g

    def sample_indices(self, batch_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(trajectory n, time t, goal g) for `batch_size` windows, each int64 [B]."""
        n = self.rng.integers(0, self.dataset.num_trajectories, size=batch_size)
        t = self.rng.integers(self.t_min, self.t_max + 1, size=batch_size)
        g = self.rng.integers(t + self.goal_min_offset, self.dataset.episode_steps + 1)
        return n, t, g

    def gather(self, n: np.ndarray, t: np.ndarray, g: np.ndarray) -> dict[str, torch.Tensor]:
        """The batch of windows at the given indices (vectorised fancy indexing, one copy per key)."""
        rows = n[:, None]
        segment = t[:, None] + self._segment
        stack = g[:, None] + self._stack
        batch: dict[str, torch.Tensor] = {}
        for key, array in self.dataset.observations.items():
            batch[key] = torch.from_numpy(array[rows, segment])
            batch[GOAL_PREFIX + key] = torch.from_numpy(array[rows, stack])
        batch["actions"] = torch.from_numpy(self.dataset.actions[rows, segment])
        batch["goal_offset"] = torch.from_numpy((g - t).astype(np.int64))
        return batch

    def sample(self, batch_size: int | None = None) -> dict[str, torch.Tensor]:
        return self.gather(*self.sample_indices(batch_size or self.batch_size))

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        while True:
            yield self.sample()

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
