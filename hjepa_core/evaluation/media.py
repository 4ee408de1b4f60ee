"""Rollout media: a GIF of the episode's frames beside the goal image, and beside a view of the level-2
sub-goal where the planner has one.

The sub-goal is a latent, not an image; it is shown as its nearest neighbour among the episode's own
observations (and the goal), by the planner's latent distance in level-2 space.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import imageio.v3 as iio
import numpy as np

SEPARATOR_PX = 2  # white column between panels
SEPARATOR_VALUE = 255


def nearest_frames(queries: np.ndarray, bank: np.ndarray) -> np.ndarray:
    """For each query latent [Q, D], the index of the nearest bank latent [M, D] by mean absolute difference."""
    return np.abs(queries[:, None, :] - bank[None, :, :]).mean(-1).argmin(1)


def side_by_side(panels: Sequence[np.ndarray], scale: int = 1) -> np.ndarray:
    """Join equal-height uint8 images [H, W, 3] left to right with a thin white separator, upscaled."""
    height = panels[0].shape[0]
    gap = np.full((height, SEPARATOR_PX, 3), SEPARATOR_VALUE, dtype=np.uint8)
    row = [panels[0]]
    for panel in panels[1:]:
        row += [gap, panel]
    joined = np.concatenate(row, axis=1)
    return joined.repeat(scale, 0).repeat(scale, 1) if scale > 1 else joined


def write_rollout_gif(
    path: Path,
    frames: Sequence[np.ndarray],
    goal_frame: np.ndarray,
    subgoal_frames: Sequence[np.ndarray] | None = None,
    fps: int = 10,
    scale: int = 1,
) -> Path:
    """Write [frame | goal | sub-goal view] per step as a looping GIF; returns the path."""
    if subgoal_frames is not None and len(subgoal_frames) != len(frames):
        raise ValueError(f"{len(subgoal_frames)} sub-goal frames for {len(frames)} frames")
    composed = [
        side_by_side([frame, goal_frame] + ([subgoal_frames[i]] if subgoal_frames is not None else []), scale)
        for i, frame in enumerate(frames)
    ]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.gif")
    iio.imwrite(tmp, np.stack(composed), duration=1000.0 / fps, loop=0)
    tmp.replace(path)
    return path
