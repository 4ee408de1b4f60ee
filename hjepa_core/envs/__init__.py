"""MuJoCo tabletop tasks, Reach and Push (paper §VII-A), Wall (Reach behind a wall with a door) and Doors (behind
a wall with two doors), with the Gymnasium API.

Importing this package registers `hjepa/Reach-v0`, `hjepa/Push-v0`, `hjepa/Wall-v0` and `hjepa/Doors-v0`; keyword arguments of
`gymnasium.make` are EnvConfig fields (`gymnasium.make("hjepa/Push-v0", obs_mode="pixels")`).
Rendering is headless: `MUJOCO_GL` defaults to `egl` (set it before this import to choose
another backend). Layouts and action semantics: tabletop.py.
"""

from __future__ import annotations

import os

# MuJoCo picks its GL backend at import time; these envs always render offscreen, so EGL unless told.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from hjepa_core.configs.env import EnvConfig  # noqa: E402
from hjepa_core.envs.doors import DoorsEnv
from hjepa_core.envs.push import PushEnv
from hjepa_core.envs.reach import ReachEnv
from hjepa_core.envs.wall import WallEnv
from hjepa_core.envs.tabletop import (
    ACTION_DIM,
    PROPRIO_DIM,
    PROPRIO_LAYOUT,
    STATE_DIM,
    STATE_LAYOUT,
    TabletopEnv,
)

ENV_CLASSES: dict[str, type[TabletopEnv]] = {"reach": ReachEnv, "push": PushEnv, "wall": WallEnv, "doors": DoorsEnv}
GYM_IDS = {"reach": "hjepa/Reach-v0", "push": "hjepa/Push-v0", "wall": "hjepa/Wall-v0", "doors": "hjepa/Doors-v0"}


def make_env(cfg: EnvConfig, render_mode: str | None = None) -> TabletopEnv:
    """The env for `cfg.task` (unwrapped: no Gymnasium checker or order wrappers)."""
    return ENV_CLASSES[cfg.task](cfg, render_mode=render_mode)


def _make_registered(task: str, render_mode: str | None = None, **fields) -> TabletopEnv:
    return make_env(EnvConfig(task=task, **fields), render_mode=render_mode)


for _task, _id in GYM_IDS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_make_registered, kwargs={"task": _task})

__all__ = [
    "ACTION_DIM",
    "DoorsEnv",
    "ENV_CLASSES",
    "GYM_IDS",
    "PROPRIO_DIM",
    "PROPRIO_LAYOUT",
    "STATE_DIM",
    "STATE_LAYOUT",
    "PushEnv",
    "ReachEnv",
    "TabletopEnv",
    "WallEnv",
    "make_env",
]
