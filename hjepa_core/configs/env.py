"""The tabletop Reach/Push environment config (paper §VII-A).

Units are SI: metres, seconds, kilograms. The world frame has its origin at the centre of
the table top (table height 0), x to the right and y away from the camera, z up.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.observation import DEFAULT_IMAGE_SIZE, DEFAULT_OBS_MODE, ObsMode

Vec3 = tuple[float, float, float]

MIN_IMAGE_SIZE = 16
MAX_IMAGE_SIZE = 256
TABLE_HEIGHT_M = 0.0  # the table top is the world's z = 0 plane
SEPARATION_FRACTION = 0.5  # min_separation_m must stay below this share of the sampling region


TaskName = Literal["reach", "push", "wall", "doors"]


class EnvConfig(StrictModel):
    """One tabletop task: 7-d proprio, 4-d actions, 100 steps (paper defaults), observed as the default experiment
    observes (`hjepa_core.configs.observation`: state; pixels are Table VII's 64x64 RGB)."""

    task: TaskName
    obs_mode: ObsMode = DEFAULT_OBS_MODE
    image_size: int = Field(DEFAULT_IMAGE_SIZE, ge=MIN_IMAGE_SIZE, le=MAX_IMAGE_SIZE, description="square RGB side, pixels")
    episode_steps: int = Field(100, ge=1, le=10_000, description="control steps before truncation")

    # Control: a in [-1, 1]^4 moves the end-effector by max_step_m * a[:3] per control step.
    max_step_m: float = Field(0.02, gt=0.0, le=0.1, description="end-effector displacement per step for |a_i| = 1")
    max_gripper_step_m: float = Field(0.02, gt=0.0, le=0.1, description="gripper opening change per step for |a_3| = 1")
    gripper_max_opening_m: float = Field(0.08, gt=0.0, le=0.2, description="gripper opening range is [0, this]")
    physics_timestep_s: float = Field(0.005, gt=0.0, le=0.02, description="MuJoCo integration step")
    physics_substeps: int = Field(10, ge=1, le=100, description="physics steps per control step")

    # Workspace: the end-effector centre is kept inside [low, high] on every axis.
    workspace_low: Vec3 = (-0.25, -0.25, 0.02)
    workspace_high: Vec3 = (0.25, 0.25, 0.20)

    # Task geometry and episode sampling.
    success_threshold_m: float = Field(0.05, gt=0.0, le=0.5, description="success: distance below this")
    min_separation_m: float = Field(
        0.10, ge=0.0, le=0.5, description="reset: min distance EE-target (reach), block-goal and EE-block (push)"
    )
    object_margin_m: float = Field(
        0.08, ge=0.0, le=0.5, description="block and goal zone are drawn this far inside the workspace xy bounds"
    )
    block_half_size_m: float = Field(0.025, gt=0.0, le=0.1, description="the push block is a cube of this half size")
    block_mass_kg: float = Field(0.1, gt=0.0, le=10.0)
    ee_radius_m: float = Field(0.02, gt=0.0, le=0.1, description="the end-effector pusher is a sphere of this radius")
    friction: float = Field(0.5, ge=0.0, le=2.0, description="sliding friction of table and block")

    @property
    def control_dt_s(self) -> float:
        """Seconds per control step."""
        return self.physics_timestep_s * self.physics_substeps

    @property
    def rest_ee_pos(self) -> Vec3:
        """The documented rest pose: centre of the workspace's far edge, at its top (`dynamics_summary`)."""
        return (
            0.5 * (self.workspace_low[0] + self.workspace_high[0]),
            self.workspace_high[1],
            self.workspace_high[2],
        )

    @property
    def rest_gripper_opening_m(self) -> float:
        """Gripper opening before the first reset: half open."""
        return 0.5 * self.gripper_max_opening_m

    @model_validator(mode="after")
    def _check_geometry(self) -> EnvConfig:
        for axis in range(3):
            if not self.workspace_low[axis] < self.workspace_high[axis]:
                raise ValueError(
                    f"workspace_low[{axis}]={self.workspace_low[axis]} must be below "
                    f"workspace_high[{axis}]={self.workspace_high[axis]}"
                )
        if self.workspace_low[2] < TABLE_HEIGHT_M + self.ee_radius_m:
            raise ValueError(
                f"workspace_low[2]={self.workspace_low[2]} would push the end-effector (ee_radius_m="
                f"{self.ee_radius_m}) into the table at z={TABLE_HEIGHT_M}"
            )
        for axis in range(2):
            width = self.workspace_high[axis] - self.workspace_low[axis]
            region = width - 2 * self.object_margin_m if self.task == "push" else width
            if region <= 0:
                raise ValueError(
                    f"object_margin_m={self.object_margin_m} leaves no room for the block inside the "
                    f"workspace (axis {axis} is {width:.3f} m wide)"
                )
            # Reset draws points by rejection sampling: keep the separation easy to satisfy.
            if self.min_separation_m >= SEPARATION_FRACTION * region:
                raise ValueError(
                    f"min_separation_m={self.min_separation_m} must be below {SEPARATION_FRACTION} x the "
                    f"{region:.3f} m wide sampling region on axis {axis}"
                )
        return self
