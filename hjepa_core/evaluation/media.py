"""Rollout media: a GIF of the episode's frames beside the goal image, and beside a view of the level-2
sub-goal where the planner has one, each panel under a label (`frame t/T`, `goal`, `sub-goal`).

Frames are small (32 or 64 pixels), so each panel is upscaled by nearest neighbour to at least
`MIN_PANEL_PX` pixels high (or by the caller's `scale`, when larger): a GIF that a browser shows at
its own size is readable without zooming.

The sub-goal is a latent, not an image; it is shown as its nearest neighbour among the episode's own
observations (and the goal), by the planner's latent distance in level-2 space.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

SEPARATOR_PX = 2  # white column between panels (before upscaling)
SEPARATOR_VALUE = 255
MIN_PANEL_PX = 192  # panels are upscaled to at least this height
LABEL_PX = 22  # the label strip above each panel
LABEL_FONT_PX = 14
LABEL_BACKGROUND = 245
LABEL_INK = (20, 20, 20)
FRAME_LABEL, GOAL_LABEL, SUBGOAL_LABEL = "frame", "goal", "sub-goal (nearest view)"


def nearest_frames(queries: np.ndarray, bank: np.ndarray) -> np.ndarray:
    """For each query latent [Q, D], the index of the nearest bank latent [M, D] by mean absolute difference."""
    return np.abs(queries[:, None, :] - bank[None, :, :]).mean(-1).argmin(1)


def panel_scale(height: int, scale: int = 1, min_panel_px: int = MIN_PANEL_PX) -> int:
    """The whole upscaling factor of a panel `height` pixels high: `scale`, or more to reach `min_panel_px`."""
    return max(int(scale), math.ceil(min_panel_px / height))


def side_by_side(panels: Sequence[np.ndarray], scale: int = 1, labels: Sequence[str] | None = None) -> np.ndarray:
    """Join equal-height uint8 images [H, W, 3] left to right with a thin white separator, upscaled by
    `scale`; with `labels`, each panel has its label in a strip above it (LABEL_PX high)."""
    if labels is not None and len(labels) != len(panels):
        raise ValueError(f"{len(labels)} labels for {len(panels)} panels")
    height = panels[0].shape[0] * scale
    gap = np.full((height + (LABEL_PX if labels is not None else 0), SEPARATOR_PX * scale, 3), SEPARATOR_VALUE,
                  dtype=np.uint8)
    row = []
    for i, panel in enumerate(panels):
        image = panel.repeat(scale, 0).repeat(scale, 1) if scale > 1 else panel
        if labels is not None:
            image = np.concatenate([label_strip(labels[i], image.shape[1]), image], axis=0)
        row += ([gap] if i else []) + [image]
    return np.concatenate(row, axis=1)


def label_strip(text: str, width: int) -> np.ndarray:
    """A LABEL_PX-high strip `width` pixels wide with `text` on it (cut at the right edge)."""
    strip = Image.new("RGB", (width, LABEL_PX), (LABEL_BACKGROUND,) * 3)
    ImageDraw.Draw(strip).text((4, (LABEL_PX - LABEL_FONT_PX) // 2 - 1), text, fill=LABEL_INK, font=_font())
    return np.asarray(strip, dtype=np.uint8)


@functools.cache
def _font() -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=LABEL_FONT_PX)  # Pillow's own scalable font (needs FreeType)
    except (OSError, TypeError, ImportError):
        return ImageFont.load_default()


def rollout_frames(
    frames: Sequence[np.ndarray],
    goal_frame: np.ndarray,
    subgoal_frames: Sequence[np.ndarray] | None = None,
    scale: int = 1,
    min_panel_px: int = MIN_PANEL_PX,
) -> list[np.ndarray]:
    """Per step, the labelled panels [frame t/T | goal | sub-goal view], upscaled (see `panel_scale`)."""
    if subgoal_frames is not None and len(subgoal_frames) != len(frames):
        raise ValueError(f"{len(subgoal_frames)} sub-goal frames for {len(frames)} frames")
    factor = panel_scale(goal_frame.shape[0], scale, min_panel_px)
    last = len(frames) - 1
    labels = [GOAL_LABEL] + ([SUBGOAL_LABEL] if subgoal_frames is not None else [])
    return [side_by_side([frame, goal_frame] + ([subgoal_frames[t]] if subgoal_frames is not None else []), factor,
                         labels=[f"{FRAME_LABEL} {t}/{last}", *labels])
            for t, frame in enumerate(frames)]


def write_rollout_gif(
    path: Path,
    frames: Sequence[np.ndarray],
    goal_frame: np.ndarray,
    subgoal_frames: Sequence[np.ndarray] | None = None,
    fps: int = 10,
    scale: int = 1,
    min_panel_px: int = MIN_PANEL_PX,
) -> Path:
    """Write the labelled [frame | goal | sub-goal view] per step as a looping GIF; returns the path."""
    composed = rollout_frames(frames, goal_frame, subgoal_frames, scale, min_panel_px)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.gif")
    iio.imwrite(tmp, np.stack(composed), duration=1000.0 / fps, loop=0)
    tmp.replace(path)
    return path
