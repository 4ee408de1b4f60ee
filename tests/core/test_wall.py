"""The Wall task: the wall stops the end-effector, its door lets it through, reset and goal are as documented,
the scripted expert succeeds and going straight for the target does not."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hjepa_core.configs.env import EnvConfig
from hjepa_core.envs import GYM_IDS, make_env
from hjepa_core.envs.wall_geometry import WALL, move_axis_by_axis
from tests.core.wall_moves import ee_after, placed, played

CFG = EnvConfig(task="wall", obs_mode="state")
FACE = WALL.half_thickness + CFG.ee_radius_m  # the end-effector centre's closest approach to y = 0


def test_the_wall_stops_the_end_effector_on_either_side():
    env = make_env(CFG)
    env.reset(seed=0)
    ee = ee_after(placed(env, [0.0, -0.1, 0.1]), [0, 1, 0, 0], 10)
    assert ee[1] == pytest.approx(-FACE)  # pressed against the near face, never inside the wall
    ee = ee_after(placed(env, [-0.1, 0.1, 0.1]), [0, -1, 0, 0], 10)
    assert ee[1] == pytest.approx(FACE)
    # pressed diagonally into the wall it slides along it: away from the door to the workspace's edge,
    # toward the door until the door lets it through
    ee = ee_after(placed(env, [0.0, -FACE, 0.05]), [-1, 1, 0, 0], 20)
    assert ee[1] == pytest.approx(-FACE) and ee[0] == pytest.approx(CFG.workspace_low[0])
    ee = ee_after(placed(env, [0.0, -FACE, 0.05]), [1, 1, 0, 0], 20)
    assert ee[1] > FACE and abs(ee[0] - WALL.doors_x[0]) > 0.5 * WALL.door_width  # through, and on past the jamb
    # no height gets over it: the wall is taller than the workspace
    ee = ee_after(placed(env, [0.0, -0.1, CFG.workspace_high[2]]), [0, 1, 1, 0], 10)
    assert ee[1] == pytest.approx(-FACE)


def test_the_door_lets_the_end_effector_through():
    env = make_env(CFG)
    env.reset(seed=0)
    ee = ee_after(placed(env, [WALL.doors_x[0], -0.1, 0.1]), [0, 1, 0, 0], 10)
    assert ee[1] == pytest.approx(0.1)  # 10 steps of 2 cm: straight through
    ee = ee_after(placed(env, [WALL.doors_x[0], 0.1, 0.1]), [0, -1, 0, 0], 10)
    assert ee[1] == pytest.approx(-0.1)


def test_axis_by_axis_moves_never_end_inside_the_wall():
    rng = np.random.default_rng(0)
    radius = CFG.ee_radius_m
    for _ in range(2000):
        old = [rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), 0.1]
        if WALL.blocked(old[0], old[1], radius):
            continue
        new = [old[0] + rng.uniform(-0.02, 0.02), old[1] + rng.uniform(-0.02, 0.02), 0.1]
        end = move_axis_by_axis(old, new, radius)
        assert not WALL.blocked(end[0], end[1], radius)


def test_reset_draws_start_and_target_either_side_left_of_the_door():
    env = make_env(CFG)
    for seed in range(50):
        env.reset(seed=seed)
        state = env.sim_state()
        ee, target = state["ee_pos"], state["target_pos"]
        assert WALL.start_y[0] <= ee[1] <= WALL.start_y[1]
        assert -WALL.start_y[1] <= target[1] <= -WALL.start_y[0]
        for point in (ee, target):
            assert WALL.start_x[0] <= point[0] <= WALL.start_x[1]
        # the straight line between them crosses y = 0 where the wall stands
        crossing = ee[0] + (target[0] - ee[0]) * (0 - ee[1]) / (target[1] - ee[1])
        assert WALL.blocked(crossing, 0.0, CFG.ee_radius_m)


def test_goal_observation_shows_the_end_effector_at_the_target_as_the_episode_started():
    env = make_env(CFG)
    obs, _ = env.reset(seed=4)
    env.step(np.array([0.5, 0.5, 0.0, 1.0], dtype=np.float32))
    goal = env.goal_observation()
    state = env.sim_state()
    np.testing.assert_allclose(goal["proprio"][:3], state["target_pos"], rtol=1e-6)
    np.testing.assert_array_equal(goal["proprio"][3:6], 0.0)
    assert goal["proprio"][6] == pytest.approx(obs["proprio"][6])  # the gripper as it started
    assert env.sim_state()["ee_pos"].tolist() == state["ee_pos"].tolist()  # the episode is untouched


def test_the_scripted_expert_succeeds_and_the_straight_line_fails():
    env = make_env(CFG)
    assert np.mean(played(env, "scripted", 40)) >= 0.95
    assert np.mean(played(env, "scripted_reach", 40)) == 0.0


def test_wall_is_a_gymnasium_env_and_draws_its_wall():
    env = gym.make(GYM_IDS["wall"], obs_mode="pixels", image_size=32)
    obs, info = env.reset(seed=1)
    assert obs["pixels"].shape == (32, 32, 3) and set(info) >= {"success", "distance"}
    assert env.unwrapped.model.ngeom > make_env(EnvConfig(task="reach")).model.ngeom  # the wall's two boxes
    env.close()
