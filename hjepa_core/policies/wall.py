"""Scripted wall reach: to a door, through it, then to the target (`hjepa_core.envs.wall`, `hjepa_core.envs.doors`).

Every step the policy re-plans from the current simulator state. With the end-effector on the target's
side of the wall it heads straight for the target. On the other side it heads for the door's entry point,
`DOOR_APPROACH_M` in front of the inflated wall, then crosses to the exit point on the far side. The height
moves toward the target's all along (the wall is taller than the workspace, so height never matters for
the door). The gripper action is the noise alone, as in scripted reach.

Which door it takes is drawn once per episode, each with equal probability (Doors has two, so the expert is
multimodal: from one state it heads left in some episodes and right in others). Where in the door it crosses is
drawn once per episode too, uniformly across the door's whole width, jambs
included, so that the data shows the wall stopping the end-effector right beside the door as well as the
door letting it through (a model that only ever saw crossings at the door's centre blurs its edges). When
the wall stops it at a jamb, it aims at the door's centre from then on.
"""

from __future__ import annotations

import numpy as np

from hjepa_core.configs.policy import OUNoiseConfig
from hjepa_core.envs.tabletop import TabletopEnv
from hjepa_core.envs.wall_geometry import WALLS
from hjepa_core.policies.base import OUNoise, to_action, toward

DOOR_APPROACH_M = 0.01  # entry and exit points lie this far from the inflated wall's faces
LANE_TOLERANCE_M = 0.005  # "at the entry point": within this of it, across and along the wall
STUCK_M = 1e-4  # a crossing step that moved the end-effector less than this was stopped by the wall


class ScriptedWall:
    name = "scripted_wall"

    def __init__(self, env: TabletopEnv, noise: OUNoiseConfig, rng: np.random.Generator):
        if env.cfg.task not in WALLS:
            raise ValueError(f"scripted_wall needs an env with a wall ({', '.join(WALLS)}), got task={env.cfg.task!r}")
        self.env = env
        self.wall = WALLS[env.cfg.task]
        self.rng = rng
        self.noise = OUNoise(noise, rng)
        self.face = self.wall.half_thickness + env.cfg.ee_radius_m + DOOR_APPROACH_M
        self.door_x = self.aim_x = self.wall.doors_x[0]
        self.crossing_from: np.ndarray | None = None

    def reset(self) -> None:
        self.noise.reset()
        doors = self.wall.doors_x  # one door draws nothing, so that Wall's data stays as it was
        self.door_x = doors[int(self.rng.integers(len(doors)))] if len(doors) > 1 else doors[0]
        self.aim_x = self.door_x + self.rng.uniform(-0.5, 0.5) * self.wall.door_width
        self.crossing_from = None

    def act(self, obs: dict[str, np.ndarray] | None = None) -> np.ndarray:
        state = self.env.sim_state()
        action = np.zeros(4)
        action[:3] = toward(state["ee_pos"], self.waypoint(state["ee_pos"], state["target_pos"]), self.env.cfg.max_step_m)
        return to_action(action + self.noise.sample())

    def waypoint(self, ee: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Where to head next from `ee` (module docstring)."""
        wall = self.wall
        if wall.near_side(ee[1]) == wall.near_side(target[1]):
            self.crossing_from = None
            return target
        side = -1.0 if wall.near_side(ee[1]) else 1.0
        at_entry = abs(ee[0] - self.aim_x) <= LANE_TOLERANCE_M and abs(ee[1] - wall.y) <= self.face + LANE_TOLERANCE_M
        if self.crossing_from is not None and abs(ee[1] - self.crossing_from[1]) < STUCK_M:
            self.aim_x = self.door_x  # stopped at a jamb: cross at the door's centre instead
            at_entry = False
        self.crossing_from = ee.copy() if at_entry else None
        y = wall.y - side * self.face if at_entry else wall.y + side * self.face
        return np.array([self.aim_x, y, target[2]])
