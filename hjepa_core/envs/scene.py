"""The tabletop scene in MJCF: table, Cartesian end-effector with a two-finger gripper, a
target (Reach, Wall, Doors) or goal zone and a free block (Push), the wall with its doors (Wall, Doors), one fixed
camera.

The end-effector is kinematic: mocap bodies that the env moves, so its motion is exactly
the clipped commanded displacement (an analytical model needs no identification) and no load
slows it (pressing down on the block squeezes it out sideways). Only its sphere collides, and
only with the block; the fingers, the target sphere and the goal disc are visual. Rendering
is tuned for fast 64x64 frames: no shadows (small shadow map, no light casts one) and no
multisampling (`offsamples="0"`).
"""

from __future__ import annotations

import mujoco

from hjepa_core.configs.env import TABLE_HEIGHT_M, EnvConfig
from hjepa_core.envs.wall_geometry import TALLER_THAN_WORKSPACE_M, WALLS

CAMERA = "fixed"
EE_BODY = "ee"
FINGER_BODIES = ("finger_left", "finger_right")
TARGET_BODY = "target"
BLOCK_BODY = "block"
BLOCK_JOINT = "block"

REACH_TARGET_RADIUS_M = 0.02  # drawn size of the Reach target sphere
FINGER_HALF_SIZE_M = (0.006, 0.006, 0.02)
GOAL_DISC_HALF_HEIGHT_M = 0.001
TABLE_HALF_SIZE_M = (0.45, 0.45, 0.02)  # wider than the workspace, so the block rarely falls off
WALL_RGBA = (0.45, 0.45, 0.55, 0.45)  # see-through, so that the fixed camera sees the target behind it
SHADOW_MAP_SIZE = 16  # shadows are off; a tiny map keeps the unused buffer cheap
TORSIONAL_FRICTION = 0.005  # MuJoCo's defaults for the second and third friction coefficients
ROLLING_FRICTION = 0.0001

# Collision bits: the end-effector sphere touches the block only; the block touches both.
_TABLE_BITS = 'contype="1" conaffinity="1"'
_BLOCK_BITS = 'contype="1" conaffinity="3"'
_EE_BITS = 'contype="2" conaffinity="0"'
_VISUAL_ONLY = 'contype="0" conaffinity="0"'


def finger_offset(cfg: EnvConfig) -> tuple[float, float]:
    """Where the fingers sit relative to the end-effector centre: each is at
    x = -/+ (gap + opening / 2), y = 0, z = height. Returns (gap, height)."""
    return cfg.ee_radius_m + FINGER_HALF_SIZE_M[0], FINGER_HALF_SIZE_M[2]


def _v(values) -> str:
    return " ".join(f"{float(x):.6g}" for x in values)


def wall_xml(cfg: EnvConfig) -> str:
    """The task's wall (`hjepa_core.envs.wall_geometry.WALLS`): one box between each two doors, drawn only:
    the env itself stops the kinematic end-effector at the wall."""
    wall = WALLS[cfg.task]
    top = cfg.workspace_high[2] + TALLER_THAN_WORKSPACE_M
    geoms = []
    for i, (left, right) in enumerate(wall.segments(cfg.workspace_low, cfg.workspace_high)):
        left, right = max(left, -TABLE_HALF_SIZE_M[0]), min(right, TABLE_HALF_SIZE_M[0])
        centre = (0.5 * (left + right), wall.y, TABLE_HEIGHT_M + 0.5 * top)
        size = (0.5 * (right - left), wall.half_thickness, 0.5 * top)
        geoms.append(f'<geom name="wall{i}" type="box" pos="{_v(centre)}" size="{_v(size)}" '
                     f'rgba="{_v(WALL_RGBA)}" {_VISUAL_ONLY}/>')
    return "".join(geoms)


def build_scene_xml(cfg: EnvConfig) -> str:
    """The MJCF text of the scene for `cfg.task`; positions of mocap bodies are set by the env."""
    r, h, f = cfg.ee_radius_m, cfg.block_half_size_m, cfg.friction
    friction = f'friction="{f:.6g} {TORSIONAL_FRICTION} {ROLLING_FRICTION}"'
    if cfg.task in ("reach", *WALLS):
        target = (
            f'<geom name="target" type="sphere" size="{REACH_TARGET_RADIUS_M}" rgba="0.1 0.8 0.2 1" {_VISUAL_ONLY}/>'
        )
        block = wall_xml(cfg) if cfg.task in WALLS else ""
    else:
        # The target body sits where the block centre should rest; the disc lies on the table.
        target = (
            f'<geom name="target" type="cylinder" size="{cfg.success_threshold_m:.6g} {GOAL_DISC_HALF_HEIGHT_M}" '
            f'pos="0 0 {-h + GOAL_DISC_HALF_HEIGHT_M:.6g}" rgba="0.1 0.8 0.2 1" {_VISUAL_ONLY}/>'
        )
        block = (
            f'<body name="{BLOCK_BODY}" pos="0 0 {TABLE_HEIGHT_M + h:.6g}">'
            f'<freejoint name="{BLOCK_JOINT}"/>'
            f'<geom name="block" type="box" size="{h:.6g} {h:.6g} {h:.6g}" mass="{cfg.block_mass_kg:.6g}" '
            f'rgba="0.2 0.3 0.9 1" {friction} {_BLOCK_BITS}/></body>'
        )
    fingers = "".join(
        f'<body name="{name}" mocap="true"><geom type="box" size="{_v(FINGER_HALF_SIZE_M)}" '
        f'rgba="0.25 0.25 0.25 1" {_VISUAL_ONLY}/></body>'
        for name in FINGER_BODIES
    )
    tx, ty, tz = TABLE_HALF_SIZE_M
    return f"""<mujoco model="hjepa_tabletop_{cfg.task}">
  <option timestep="{cfg.physics_timestep_s:.6g}">
    <!-- no solver warm start: the physics state is then exactly qpos, qvel and mocap poses,
         so set_sim_state restores a trajectory bit for bit -->
    <flag warmstart="disable"/>
  </option>
  <visual>
    <global offwidth="{cfg.image_size}" offheight="{cfg.image_size}"/>
    <quality shadowsize="{SHADOW_MAP_SIZE}" offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <worldbody>
    <light directional="true" pos="0 0 1" dir="0 0 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>
    <geom name="table" type="box" size="{tx} {ty} {tz}" pos="0 0 {TABLE_HEIGHT_M - tz:.6g}"
          rgba="0.72 0.66 0.56 1" {friction} {_TABLE_BITS}/>
    <camera name="{CAMERA}" pos="0 -0.62 0.62" xyaxes="1 0 0 0 0.707 0.707" fovy="45"/>
    <body name="{TARGET_BODY}" mocap="true">{target}</body>
    <body name="{EE_BODY}" mocap="true">
      <geom name="ee" type="sphere" size="{r:.6g}" rgba="0.85 0.2 0.2 1" {_EE_BITS}/>
    </body>
    {fingers}
    {block}
  </worldbody>
</mujoco>
"""


def build_model(cfg: EnvConfig) -> mujoco.MjModel:
    """Compile the scene for `cfg`."""
    return mujoco.MjModel.from_xml_string(build_scene_xml(cfg))
