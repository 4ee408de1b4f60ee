"""Wall: reach a target on the far side of a wall, through its one door (a task greedy search cannot solve).

Geometry (metres, world frame: x right, y away from the camera, z up, the table top at z = 0), fixed
for every episode and drawn in the scene:

- the wall stands across the whole table along y = 0, `WALL.half_thickness` (1.5 cm) either side
  (`hjepa_core.envs.wall_geometry.WALL`),
  taller than the workspace, so the end-effector can neither pass over nor around it;
- its door is a gap `WALL.door_width` (12 cm) wide centred at x = `WALL.doors_x` (0.15 m): the
  end-effector sphere (radius `ee_radius_m`, 2 cm) passes where its centre is within 4 cm of x = 0.15;
- the end-effector is kinematic, so the env stops it at the wall: each control step moves it axis
  by axis (x, then y, then z) and clamps the move at the wall's faces inflated by the sphere's radius
  (a sphere that meets the wall slides along it; its corners are treated as a cube's, conservatively).

Reset draws, in this order from the episode seed: the end-effector start in the near half (y in
[-0.23, -0.07]), x in [-0.23, 0.05] and z anywhere in the workspace; the target in the far half
(y in [0.07, 0.23]) with the same x and z ranges; the gripper opening uniformly in
[0, gripper_max_opening_m]. Start and target therefore lie 10 to 28 cm left of the door's centre
line: the straight line between them always meets the wall, and the shortest way round leaves the
target first, to the door.

`distance` is the 3-D end-effector-to-target distance; success is distance < 5 cm by default. The
goal observation is the end-effector resting at the target with the gripper as the episode started (a
configuration the task can end in, as in Reach).
"""

from __future__ import annotations

import numpy as np

from hjepa_core.envs.reach import ReachEnv
from hjepa_core.envs.wall_geometry import WALLS, WallGeometry, move_axis_by_axis


class WallEnv(ReachEnv):
    """The wall task (module docstring): Reach's target, distance and goal, behind a wall with one door."""

    @property
    def wall(self) -> WallGeometry:
        """This task's wall (`WALLS`, which the scene and the scripted expert read too)."""
        return WALLS[self.cfg.task]

    def _sample_episode(self, rng: np.random.Generator) -> None:
        cfg, wall = self.cfg, self.wall
        z_low, z_high = cfg.workspace_low[2], cfg.workspace_high[2]
        near = [wall.start_x[0], wall.start_y[0], z_low], [wall.start_x[1], wall.start_y[1], z_high]
        far = [wall.start_x[0], -wall.start_y[1], z_low], [wall.start_x[1], -wall.start_y[0], z_high]
        ee = self._uniform(rng, *near)
        target = self._uniform(rng, *far)
        self._place_ee(ee, rng.uniform(0.0, cfg.gripper_max_opening_m))
        self._place_target(target)

    def _obstacles(self) -> dict:
        return {"wall": self.wall.obstacle()}

    def _constrain_move(self, old: list[float], new: list[float]) -> list[float]:
        return move_axis_by_axis(old, new, self.cfg.ee_radius_m, self.wall)
