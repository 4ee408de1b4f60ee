"""The Doors task: the wall stops the end-effector between its two doors, both doors let it through, reset and
goal are as documented, the scripted expert succeeds through either door, going straight does not, and the manual
MPC's model and cost know both doors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.planner import MPCConfig, ReachCostConfig
from hjepa_core.envs import GYM_IDS, make_env
from hjepa_core.envs.wall_geometry import DOORS, move_axis_by_axis
from hjepa_core.planning.costs import wall_cost
from hjepa_core.planning.mpc import TabletopModel
from tests.core.wall_moves import ee_after, placed, played

CFG = EnvConfig(task="doors", obs_mode="state")
FACE = DOORS.half_thickness + CFG.ee_radius_m  # the end-effector centre's closest approach to y = 0
LEFT, RIGHT = DOORS.doors_x


def test_the_wall_stops_the_end_effector_between_the_doors_and_beyond_them():
    env = make_env(CFG)
    env.reset(seed=0)
    for x in (0.0, -0.24, 0.24):  # between the doors, and outside each
        assert ee_after(placed(env, [x, -0.1, 0.1]), [0, 1, 0, 0], 10)[1] == pytest.approx(-FACE)
        assert ee_after(placed(env, [x, 0.1, 0.1]), [0, -1, 0, 0], 10)[1] == pytest.approx(FACE)


@pytest.mark.parametrize("door", DOORS.doors_x)
def test_either_door_lets_the_end_effector_through(door):
    env = make_env(CFG)
    env.reset(seed=0)
    assert ee_after(placed(env, [door, -0.1, 0.1]), [0, 1, 0, 0], 10)[1] == pytest.approx(0.1)
    assert ee_after(placed(env, [door, 0.1, 0.1]), [0, -1, 0, 0], 10)[1] == pytest.approx(-0.1)
    # pressed diagonally into the wall from between the doors, it slides toward the door it heads for and through
    side = np.sign(door)
    ee = ee_after(placed(env, [0.0, -FACE, 0.05]), [side, 1, 0, 0], 25)
    assert ee[1] > FACE


def test_axis_by_axis_moves_never_end_inside_the_wall_and_the_mpc_model_moves_alike():
    rng = np.random.default_rng(0)
    radius = CFG.ee_radius_m
    model = TabletopModel(make_env(CFG).dynamics_summary(), MPCConfig())
    olds, news, ends = [], [], []
    while len(olds) < 2000:
        old = [rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), 0.1]
        if DOORS.blocked(old[0], old[1], radius):
            continue
        new = [old[0] + rng.uniform(-0.02, 0.02), old[1] + rng.uniform(-0.02, 0.02), 0.1]
        end = move_axis_by_axis(old, new, radius, DOORS)
        assert not DOORS.blocked(end[0], end[1], radius)
        olds.append(old), news.append(new), ends.append(end)
    batched = model.stop_at_wall(torch.tensor(olds), torch.tensor(news)).numpy()
    ends = np.array(ends)
    # exactly at a jamb the float64 env and the float32 model may round the contact either way
    jambs = np.array([door + side * (0.5 * DOORS.door_width - radius) for door in DOORS.doors_x for side in (-1, 1)])
    clear = np.abs(ends[:, :1] - jambs).min(1) > 1e-6
    assert clear.mean() > 0.98
    np.testing.assert_allclose(batched[clear], ends[clear], atol=1e-6)


def test_reset_draws_start_and_target_between_the_doors_either_side_of_the_wall():
    env = make_env(CFG)
    for seed in range(50):
        env.reset(seed=seed)
        state = env.sim_state()
        ee, target = state["ee_pos"], state["target_pos"]
        assert DOORS.start_y[0] <= ee[1] <= DOORS.start_y[1]
        assert -DOORS.start_y[1] <= target[1] <= -DOORS.start_y[0]
        for point in (ee, target):
            assert LEFT < DOORS.start_x[0] <= point[0] <= DOORS.start_x[1] < RIGHT
        crossing = ee[0] + (target[0] - ee[0]) * (0 - ee[1]) / (target[1] - ee[1])
        assert DOORS.blocked(crossing, 0.0, CFG.ee_radius_m)


def test_goal_observation_shows_the_end_effector_at_the_target_as_the_episode_started():
    env = make_env(CFG)
    obs, _ = env.reset(seed=4)
    env.step(np.array([0.5, 0.5, 0.0, 1.0], dtype=np.float32))
    goal = env.goal_observation()
    np.testing.assert_allclose(goal["proprio"][:3], env.sim_state()["target_pos"], rtol=1e-6)
    assert goal["proprio"][6] == pytest.approx(obs["proprio"][6])


def test_the_scripted_expert_succeeds_through_either_door_and_the_straight_line_fails():
    env = make_env(CFG)
    crossed_at = []

    def crossing(before, after):
        if before[1] < 0 <= after[1]:
            crossed_at.append(after[0])

    assert np.mean(played(env, "scripted", 40, crossing)) >= 0.95
    assert np.mean(played(env, "scripted_reach", 40)) == 0.0
    # multimodal: each door carries at least a quarter of the expert's crossings
    left = np.mean(np.array(crossed_at) < 0)
    assert len(crossed_at) >= 38 and 0.25 <= left <= 0.75


def test_the_manual_cost_measures_the_way_round_through_the_nearer_door():
    wall = make_env(CFG).dynamics_summary()["wall"]
    target = torch.tensor([0.0, 0.1, 0.1])
    ee = torch.tensor([[[0.10, -0.1, 0.1]], [[-0.10, -0.1, 0.1]]])  # mirror images: the same way round
    cost = wall_cost(ee, target, torch.zeros(2, 1, 4), ReachCostConfig(), wall)
    assert cost[0] == pytest.approx(cost[1].item())
    through_right = np.hypot(RIGHT - 0.10, 0.1) + np.hypot(RIGHT, 0.1)
    distance = cost[0].item() / (ReachCostConfig().distance_weight + ReachCostConfig().terminal_weight)
    assert distance == pytest.approx(through_right, rel=1e-5)


def test_doors_is_a_gymnasium_env_and_draws_three_pieces_of_wall():
    env = gym.make(GYM_IDS["doors"], obs_mode="pixels", image_size=32)
    obs, info = env.reset(seed=1)
    assert obs["pixels"].shape == (32, 32, 3) and set(info) >= {"success", "distance"}
    walls = make_env(EnvConfig(task="wall")).model.ngeom
    assert env.unwrapped.model.ngeom == walls + 1  # one box more than Wall's two
    env.close()
