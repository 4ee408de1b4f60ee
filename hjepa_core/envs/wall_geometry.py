"""The wall tasks' fixed geometry, and how it stops the kinematic end-effector (`hjepa_core.envs.wall`,
`hjepa_core.envs.doors`).

Shared by the envs, their scene, their scripted expert and the manual MPC's analytical model, so that all four
agree on where the wall and its doors are.
"""

from __future__ import annotations

from dataclasses import dataclass

TALLER_THAN_WORKSPACE_M = 0.02  # the wall rises this far above the workspace top


@dataclass(frozen=True)
class WallGeometry:
    """A wall across the table and its doors (the task modules state the geometry); one for every episode."""

    y: float = 0.0
    half_thickness: float = 0.015
    doors_x: tuple[float, ...] = (0.15,)  # the doors' centres, left to right
    door_width: float = 0.12
    start_y: tuple[float, float] = (-0.23, -0.07)  # the near half; the target's is its mirror image
    start_x: tuple[float, float] = (-0.23, 0.05)

    def segments(self, workspace_low, workspace_high) -> list[tuple[float, float]]:
        """The wall's x extents between the doors, the outer two reaching past the workspace."""
        half_door = 0.5 * self.door_width
        edges = [workspace_low[0] - 1.0]
        for x in self.doors_x:
            edges += [x - half_door, x + half_door]
        edges.append(workspace_high[0] + 1.0)
        return list(zip(edges[::2], edges[1::2]))

    def nearest_door(self, x: float) -> float:
        return min(self.doors_x, key=lambda door: abs(x - door))

    def blocked(self, x: float, y: float, radius: float) -> bool:
        """Whether a sphere of `radius` centred at (x, y) overlaps the wall (its corners as a cube's)."""
        if abs(y - self.y) >= self.half_thickness + radius:
            return False
        return abs(x - self.nearest_door(x)) > 0.5 * self.door_width - radius

    def near_side(self, y: float) -> bool:
        return y < self.y

    def obstacle(self) -> dict:
        """The wall as `dynamics_summary` reports it (read by the manual MPC's model and cost)."""
        return {"y_m": self.y, "half_thickness_m": self.half_thickness, "doors_x_m": list(self.doors_x),
                "door_width_m": self.door_width,
                "stops": "the end-effector moves along x, then y, then z, each stopped at the wall's faces "
                         "inflated by its radius; the doors let it through"}


WALL = WallGeometry()
# Two doors symmetric about the table's centre line, start and target between them: either door is a
# shortest way round, and a straight line never is.
DOORS = WallGeometry(doors_x=(-0.15, 0.15), start_x=(-0.07, 0.07))
WALLS = {"wall": WALL, "doors": DOORS}  # the tasks that have a wall, and theirs


def move_axis_by_axis(old: list[float], new: list[float], radius: float, wall: WallGeometry = WALL) -> list[float]:
    """Where the end-effector ends when it is commanded from `old` to `new` (both inside the workspace):
    the move is made along x, then y, then z, and each axis's move stops at the inflated wall's face."""
    x, y, z = old
    target_x, target_y, target_z = new
    if not wall.blocked(target_x, y, radius):
        x = target_x
    else:  # sliding along the wall face (|y| within reach of the wall): stop at the jamb of the door it is in
        door, half_door = wall.nearest_door(x), 0.5 * wall.door_width - radius
        x = min(max(target_x, door - half_door), door + half_door)
    if wall.blocked(x, target_y, radius):
        face = wall.half_thickness + radius
        y = wall.y - face if wall.near_side(y) else wall.y + face
    else:
        y = target_y
    return [x, y, target_z]
