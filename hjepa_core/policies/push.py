"""Scripted push: get behind the block (seen from the goal), then push it to the goal zone.

Every step the policy re-plans from the current simulator state, in the table plane:
  u    = unit vector from the block centre to the goal centre,
  pre  = the pre-push point, `approach_distance` behind the block along -u.
It then does the first of:
  1. hold still once the block is within `HOLD_DISTANCE_M` of the goal;
  2. push, when the pusher is low and in the lane behind the block: move along u, steering
     back onto the line through the block centre, slowing as the block nears the goal;
  3. go straight to `pre` at push height, when that straight path clears the block;
  4. lift to the safe height (above the block), when low;
  5. travel to `pre` at the safe height.
"""

from __future__ import annotations

import math

import numpy as np

from hjepa_core.configs.policy import OUNoiseConfig
from hjepa_core.envs.tabletop import TabletopEnv
from hjepa_core.policies.base import OUNoise, to_action, toward

HOLD_DISTANCE_M = 0.01  # block this close to the goal centre: stop pushing
APPROACH_GAP_M = 0.015  # pre-push point clearance beyond the block's corner
CLEARANCE_GAP_M = 0.005  # a path clears the block if it passes this far beyond its corner
SAFE_HEIGHT_GAP_M = 0.02  # pusher bottom this far above the block top when travelling over it
HEIGHT_TOLERANCE_M = 0.005  # "at the safe height" within this
LANE_HALF_WIDTH_FRACTION = 0.8  # of the block half size: how far off the centre line a push may go
PUSH_HEIGHT_BAND_FRACTION = 0.5  # of the block half size: how far above push height a push may go
STEERING_GAIN = 50.0  # lateral correction per metre of offset from the centre line


def _segment_distance(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> float:
    """Distance from `point` to the segment [start, end] (2-d)."""
    span = end - start
    length2 = float(span @ span)
    t = 0.0 if length2 == 0.0 else float(np.clip((point - start) @ span / length2, 0.0, 1.0))
    return float(np.linalg.norm(start + t * span - point))


class ScriptedPush:
    name = "scripted_push"

    def __init__(self, env: TabletopEnv, noise: OUNoiseConfig, rng: np.random.Generator):
        if env.cfg.task != "push":
            raise ValueError(f"scripted_push needs a push env, got task={env.cfg.task!r}")
        cfg = env.cfg
        self.env = env
        self.noise = OUNoise(noise, rng)
        half, radius = cfg.block_half_size_m, cfg.ee_radius_m
        corner = half * math.sqrt(2.0)  # the block's largest horizontal extent from its centre
        self.approach_distance = corner + radius + APPROACH_GAP_M
        self.clearance = corner + radius + CLEARANCE_GAP_M
        self.behind_distance = half  # pusher centre behind the block's back face plane: in push range
        self.lane_half_width = LANE_HALF_WIDTH_FRACTION * half
        self.push_band = PUSH_HEIGHT_BAND_FRACTION * half
        self.push_z = float(np.clip(half, cfg.workspace_low[2], cfg.workspace_high[2]))
        self.safe_z = float(min(2.0 * half + radius + SAFE_HEIGHT_GAP_M, cfg.workspace_high[2]))

    def reset(self) -> None:
        self.noise.reset()

    def act(self, obs: dict[str, np.ndarray] | None = None) -> np.ndarray:
        action = np.zeros(4)
        action[:3] = self._plan(self.env.sim_state())
        return to_action(action + self.noise.sample())

    def _plan(self, state: dict[str, np.ndarray]) -> np.ndarray:
        max_step = self.env.cfg.max_step_m
        ee = state["ee_pos"]
        block, goal = state["block_pos"][:2], state["target_pos"][:2]
        to_goal = goal - block
        remaining = float(np.linalg.norm(to_goal))
        if remaining < HOLD_DISTANCE_M:
            return np.zeros(3)
        u = to_goal / remaining
        pre = block - self.approach_distance * u
        rel = ee[:2] - block
        along = float(rel @ u)
        offset = rel - along * u  # from the centre line to the pusher
        low = ee[2] < self.push_z + self.push_band

        if low and along < -self.behind_distance and np.linalg.norm(offset) < self.lane_half_width:
            direction = u - STEERING_GAIN * offset
            direction /= np.linalg.norm(direction)
            step = min(max_step, remaining)
            target_xy = ee[:2] + step * direction
            return toward(ee, np.array([*target_xy, self.push_z]), max_step)
        if _segment_distance(block, ee[:2], pre) > self.clearance:
            return toward(ee, np.array([*pre, self.push_z]), max_step)
        if ee[2] < self.safe_z - HEIGHT_TOLERANCE_M:
            return toward(ee, np.array([*ee[:2], self.safe_z]), max_step)
        return toward(ee, np.array([*pre, self.safe_z]), max_step)
