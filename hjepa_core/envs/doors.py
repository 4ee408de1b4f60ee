"""Doors: reach a target on the far side of a wall through either of its two doors (a task greedy search cannot
solve, whose scripted expert is multimodal: from the same start it goes left in some episodes and right in others).

Geometry (metres, world frame: x right, y away from the camera, z up, the table top at z = 0), fixed
for every episode and drawn in the scene; the wall is Wall's (`hjepa_core.envs.wall`) with two doors
(`hjepa_core.envs.wall_geometry.DOORS`):

- the wall stands across the whole table along y = 0, 1.5 cm either side, taller than the workspace;
- its two doors are gaps 12 cm wide centred at x = -0.15 m and x = +0.15 m: the end-effector sphere
  (radius 2 cm) passes where its centre is within 4 cm of a door's centre line;
- the end-effector is kinematic and the env stops it at the wall as Wall's does (axis by axis, clamped at
  the faces inflated by the sphere's radius).

Reset draws, in this order from the episode seed: the end-effector start in the near half (y in
[-0.23, -0.07]), x in [-0.07, 0.07] and z anywhere in the workspace; the target in the far half
(y in [0.07, 0.23]) with the same x and z ranges; the gripper opening uniformly in
[0, gripper_max_opening_m]. Start and target lie between the doors, so the straight line between them
always meets the wall, and the ways round through the two doors differ in length by at most 28 cm
(twice the largest x offset from the centre line): the scripted expert takes either door with equal
probability (`hjepa_core.policies.wall`).

`distance`, success (distance < 5 cm by default) and the goal observation (the end-effector resting at
the target with the gripper as the episode started) are Reach's and Wall's.
"""

from __future__ import annotations

from hjepa_core.envs.wall import WallEnv


class DoorsEnv(WallEnv):
    """The doors task (module docstring): Wall's env, whose `wall` is `WALLS["doors"]`."""
