"""The MuJoCo Reach/Push envs: determinism, control semantics, goals, simulator state, configs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from pydantic import ValidationError

from hjepa_core.configs.env import EnvConfig
from hjepa_core.envs import GYM_IDS, PROPRIO_DIM, STATE_DIM, STATE_LAYOUT, PushEnv, make_env
from hjepa_core.policies import make_policy

SMALL = 32  # image side for the pixel tests: same code path, quicker


def rollout(env, seed: int, actions: np.ndarray) -> list[tuple[dict, dict]]:
    obs, info = env.reset(seed=seed)
    steps = [(obs, info)]
    for action in actions:
        obs, _, _, _, info = env.step(action)
        steps.append((obs, info))
    return steps


def assert_same_rollout(a: list[tuple[dict, dict]], b: list[tuple[dict, dict]]) -> None:
    assert len(a) == len(b)
    for (obs_a, info_a), (obs_b, info_b) in zip(a, b):
        assert obs_a.keys() == obs_b.keys()
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
        assert info_a == info_b


def random_actions(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(n, 4)).astype(np.float32)


@pytest.mark.parametrize("task", ["reach", "push"])
def test_same_seed_gives_the_same_episode_bit_for_bit(task):
    cfg = EnvConfig(task=task, obs_mode="pixels", image_size=SMALL)
    actions = random_actions(15)
    first, second = make_env(cfg), make_env(cfg)
    run_a = rollout(first, 7, actions)
    assert_same_rollout(run_a, rollout(second, 7, actions))
    assert_same_rollout(run_a, rollout(first, 7, actions))  # a reused env replays it too
    other = rollout(second, 8, actions)
    assert not np.array_equal(run_a[0][0]["pixels"], other[0][0]["pixels"])
    assert not np.array_equal(run_a[0][0]["proprio"], other[0][0]["proprio"])
    assert run_a[0][0]["pixels"].dtype == np.uint8 and run_a[0][0]["pixels"].shape == (SMALL, SMALL, 3)
    assert run_a[0][0]["proprio"].dtype == np.float32 and run_a[0][0]["proprio"].shape == (PROPRIO_DIM,)


def test_scripted_push_episode_is_deterministic_through_contacts():
    cfg = EnvConfig(task="push", obs_mode="state")
    runs = []
    for _ in range(2):
        env = make_env(cfg)
        obs, _ = env.reset(seed=3)
        policy = make_policy("scripted", env, np.random.default_rng(3))
        policy.reset()
        states = [obs["state"]]
        for _ in range(cfg.episode_steps):
            obs, *_ = env.step(policy.act(obs))
            states.append(obs["state"])
        runs.append(np.stack(states))
    np.testing.assert_array_equal(runs[0], runs[1])
    block = runs[0][:, STATE_LAYOUT["block_pos"]]
    assert np.linalg.norm(block[-1] - block[0]) > 0.05  # the block really was pushed


def test_actions_are_clipped_scaled_and_kept_in_the_workspace():
    cfg = EnvConfig(task="reach", obs_mode="state")
    env = make_env(cfg)
    low, high = np.array(cfg.workspace_low), np.array(cfg.workspace_high)
    env.reset(seed=1)
    start = env.sim_state()
    env.step(np.array([5.0, -5.0, 0.5, 9.0]))
    big = env.sim_state()
    env.set_sim_state(start)
    env.step(np.array([1.0, -1.0, 0.5, 1.0]))
    clipped = env.sim_state()
    np.testing.assert_array_equal(big["ee_pos"], clipped["ee_pos"])
    np.testing.assert_array_equal(big["gripper"], clipped["gripper"])

    # The analytical update of dynamics_summary() holds exactly, walls included.
    env.reset(seed=2)
    summary = env.dynamics_summary()
    for action in random_actions(150, seed=3) * 3.0:
        before = env.sim_state()
        obs, *_ = env.step(action)
        after = env.sim_state()
        a = np.clip(action.astype(np.float64), -1, 1)
        expected = np.clip(before["ee_pos"] + summary["max_step_m"] * a[:3], low, high)
        np.testing.assert_array_equal(after["ee_pos"], expected)
        opening = np.clip(before["gripper"] + summary["max_gripper_step_m"] * a[3], 0, cfg.gripper_max_opening_m)
        np.testing.assert_array_equal(after["gripper"], opening)
        np.testing.assert_allclose(after["ee_vel"], (expected - before["ee_pos"]) / summary["control_dt_s"])
        np.testing.assert_allclose(obs["proprio"][:3], expected, rtol=1e-6)

    # Pushing into a corner stops exactly at the workspace limits.
    for _ in range(60):
        obs, *_ = env.step(np.array([1.0, 1.0, -1.0, -1.0]))
    np.testing.assert_array_equal(env.sim_state()["ee_pos"], [high[0], high[1], low[2]])
    assert env.sim_state()["gripper"][0] == 0.0
    np.testing.assert_array_equal(obs["proprio"][3:6], 0.0)  # no motion against the wall


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((1, 4)), np.array([0.0, np.nan, 0.0, 0.0])])
def test_bad_actions_raise(bad):
    env = make_env(EnvConfig(task="reach", obs_mode="state"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


@pytest.mark.parametrize("task", ["reach", "push"])
def test_gymnasium_make_info_and_truncation(task):
    env = gym.make(GYM_IDS[task], obs_mode="state", episode_steps=5)  # with Gymnasium's checker
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["state"].shape == (STATE_DIM,)
    assert set(info) == {"success", "ever_success", "distance"}
    for step in range(1, 6):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert not terminated and truncated == (step == 5)
        assert reward == -info["distance"]
        assert info["success"] == (info["distance"] < 0.05)
    env.close()
    with pytest.raises(ValidationError, match="image_size"):
        gym.make(GYM_IDS[task], image_size=4)


def test_success_and_ever_success_follow_the_distance():
    env = make_env(EnvConfig(task="reach", obs_mode="state"))
    env.reset(seed=4)
    state = env.sim_state()
    state["ee_pos"] = state["target_pos"] + np.array([0.03, 0.0, 0.0])  # inside 5 cm
    env.set_sim_state(state)
    _, _, _, _, info = env.step(np.zeros(4))
    assert info["success"] and info["ever_success"]
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
    assert not info["success"] and info["ever_success"]
    assert info["distance"] == pytest.approx(0.03 + 5 * 0.02)


def test_reset_draws_documented_placements():
    for task in ("reach", "push"):
        cfg = EnvConfig(task=task, obs_mode="state")
        env = make_env(cfg)
        low, high = np.array(cfg.workspace_low), np.array(cfg.workspace_high)
        targets = []
        for seed in range(40):
            env.reset(seed=seed)
            s = env.sim_state()
            assert np.all(s["ee_pos"] >= low) and np.all(s["ee_pos"] <= high)
            assert 0.0 <= s["gripper"][0] <= cfg.gripper_max_opening_m
            if task == "reach":
                assert np.all(s["target_pos"] >= low) and np.all(s["target_pos"] <= high)
                assert np.linalg.norm(s["ee_pos"] - s["target_pos"]) >= cfg.min_separation_m
            else:
                inner_low, inner_high = low[:2] + cfg.object_margin_m, high[:2] - cfg.object_margin_m
                for point in (s["block_pos"][:2], s["target_pos"][:2]):
                    assert np.all(point >= inner_low) and np.all(point <= inner_high)
                assert np.linalg.norm(s["block_pos"][:2] - s["target_pos"][:2]) >= cfg.min_separation_m
                assert np.linalg.norm(s["block_pos"][:2] - s["ee_pos"][:2]) >= cfg.min_separation_m
                assert s["block_pos"][2] == pytest.approx(cfg.block_half_size_m)
            targets.append(s["target_pos"])
        assert len({tuple(t) for t in targets}) == len(targets)


@pytest.mark.parametrize("task", ["reach", "push"])
def test_goal_observation_shows_the_goal_and_leaves_the_episode_alone(task):
    cfg = EnvConfig(task=task, obs_mode="pixels", image_size=SMALL)
    env, twin = make_env(cfg), make_env(cfg)
    actions = random_actions(6, seed=5)
    obs, _ = env.reset(seed=11)
    twin.reset(seed=11)
    env.step(actions[0])
    twin.step(actions[0])
    before = env.sim_state()
    goal = env.goal_observation()
    after = env.sim_state()
    for key in before:
        np.testing.assert_array_equal(before[key], after[key])
    assert_same_rollout(
        [(o, i) for o, _, _, _, i in (env.step(a) for a in actions[1:])],
        [(o, i) for o, _, _, _, i in (twin.step(a) for a in actions[1:])],
    )

    assert goal.keys() == obs.keys()
    assert not np.array_equal(goal["pixels"], obs["pixels"])
    expected_ee = before["target_pos"] if task == "reach" else env.goal_pusher_pos()
    np.testing.assert_allclose(goal["proprio"][:3], expected_ee, rtol=1e-6)
    np.testing.assert_array_equal(goal["proprio"][3:6], 0.0)
    assert goal["proprio"][6] == pytest.approx(obs["proprio"][6])  # the gripper as the episode started

    # In state mode, the goal's block sits in the goal zone (push) and no pixels appear.
    state_env = make_env(cfg.model_copy(update={"obs_mode": "state"}))
    state_env.reset(seed=11)
    goal_state = state_env.goal_observation()["state"]
    assert "pixels" not in state_env.goal_observation()
    if task == "push":
        # the block in the goal zone with the yaw it started with: a straight push translates it
        np.testing.assert_allclose(goal_state[STATE_LAYOUT["block_pos"]], before["target_pos"], rtol=1e-6)
        start_quat = state_env.reset(seed=11)[0]["state"][STATE_LAYOUT["block_quat"]]
        assert abs(start_quat[0]) < 1.0  # the reset drew a non-zero yaw
        np.testing.assert_allclose(goal_state[STATE_LAYOUT["block_quat"]], start_quat, rtol=1e-6)
    assert state_env._renderer is None  # nothing was rendered in state mode

    # The goal's camera frame, for media: the goal observation's pixels, in either obs mode
    np.testing.assert_array_equal(env.goal_frame(), goal["pixels"])
    pixel_twin = make_env(cfg)
    pixel_twin.reset(seed=11)
    posed = state_env.sim_state()
    np.testing.assert_array_equal(state_env.goal_frame(), pixel_twin.goal_observation()["pixels"])
    for key, value in state_env.sim_state().items():  # rendering the goal left the episode where it was
        np.testing.assert_array_equal(value, posed[key])


def test_sim_state_round_trip_reproduces_the_rollout():
    cfg = EnvConfig(task="push", obs_mode="pixels", image_size=SMALL)
    source = make_env(cfg)
    obs, _ = source.reset(seed=5)
    policy = make_policy("scripted", source, np.random.default_rng(5))
    policy.reset()
    actions = []
    for _ in range(30):  # into contact with the block
        action = policy.act(obs)
        obs, *_ = source.step(action)
        actions.append(action)
    snapshot = source.sim_state()
    assert np.linalg.norm(snapshot["block_vel"]) > 0.0  # mid-push: the block is moving
    more = [policy.act(obs) for _ in range(1)] + list(random_actions(20, seed=9))
    expected = [source.step(a) for a in more]

    copy = make_env(cfg)
    copy.reset(seed=999)
    copy.set_sim_state(snapshot)
    restored = copy.sim_state()
    for key in snapshot:
        np.testing.assert_array_equal(restored[key], snapshot[key])
    for (obs_a, r_a, term_a, trunc_a, info_a), action in zip(expected, more):
        obs_b, r_b, term_b, trunc_b, info_b = copy.step(action)
        np.testing.assert_array_equal(obs_a["pixels"], obs_b["pixels"])
        np.testing.assert_array_equal(obs_a["proprio"], obs_b["proprio"])
        assert (r_a, term_a, trunc_a, info_a) == (r_b, term_b, trunc_b, info_b)

    with pytest.raises(KeyError, match="block_quat"):
        copy.set_sim_state({k: v for k, v in snapshot.items() if k != "block_quat"})
    with pytest.raises(ValueError, match="ee_pos"):
        copy.set_sim_state({**snapshot, "ee_pos": np.zeros(2)})


class SweepingPushEnv(PushEnv):
    """Push with the jump shortcut turned off: the end-effector always sweeps its path."""

    def _path_is_clear(self, start, end) -> bool:
        return False


class CountingPushEnv(PushEnv):
    """Push that counts how often it jumps and how often it sweeps."""

    def __init__(self, cfg):
        super().__init__(cfg)
        self.paths = {True: 0, False: 0}

    def _path_is_clear(self, start, end) -> bool:
        clear = super()._path_is_clear(start, end)
        self.paths[clear] += 1
        return clear


def test_jumping_over_clear_paths_is_the_same_physics_as_sweeping():
    cfg = EnvConfig(task="push", obs_mode="state")
    fast, reference = CountingPushEnv(cfg), SweepingPushEnv(cfg)
    for seed in range(4):
        for env in (fast, reference):
            env.reset(seed=seed)
        policy = make_policy("scripted", fast, np.random.default_rng(seed))
        policy.reset()
        for _ in range(cfg.episode_steps):
            action = policy.act(None)
            obs_fast, *_ = fast.step(action)
            obs_ref, *_ = reference.step(action)
            np.testing.assert_array_equal(obs_fast["state"], obs_ref["state"])
            np.testing.assert_array_equal(fast.sim_state()["block_vel"], reference.sim_state()["block_vel"])
    assert fast.paths[True] > 0 and fast.paths[False] > 0  # both ways were taken


def test_dynamics_summary_names_the_model_constants():
    cfg = EnvConfig(task="push", max_step_m=0.03, friction=0.7)
    summary = make_env(cfg).dynamics_summary()
    assert summary["max_step_m"] == 0.03 and summary["friction"] == 0.7
    assert summary["workspace_low"] == list(cfg.workspace_low)
    assert summary["block_half_size_m"] == cfg.block_half_size_m
    assert summary["ee_radius_m"] == cfg.ee_radius_m
    assert summary["table_height_m"] == 0.0
    assert summary["control_dt_s"] == pytest.approx(cfg.physics_timestep_s * cfg.physics_substeps)
    assert summary["block_mass_kg"] == cfg.block_mass_kg


def test_state_observation_layout_matches_the_simulator():
    env = make_env(EnvConfig(task="push", obs_mode="state"))
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.3, -0.2, 0.1, 0.5]))
    s = env.sim_state()
    for key, part in STATE_LAYOUT.items():
        np.testing.assert_allclose(obs["state"][part], s[key], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(obs["state"][:PROPRIO_DIM], obs["proprio"])
    reach = make_env(EnvConfig(task="reach", obs_mode="state"))
    obs, _ = reach.reset(seed=2)
    np.testing.assert_array_equal(obs["state"][STATE_LAYOUT["block_pos"]], 0.0)
    np.testing.assert_array_equal(obs["state"][STATE_LAYOUT["block_quat"]], [1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"task": "lift"}, "task"),
        ({"obs_mode": "depth"}, "obs_mode"),
        ({"image_size": 8}, "image_size"),
        ({"image_size": 1024}, "image_size"),
        ({"episode_steps": 0}, "episode_steps"),
        ({"max_step_m": -0.01}, "max_step_m"),
        ({"physics_substeps": 0}, "physics_substeps"),
        ({"success_threshold_m": 0.0}, "success_threshold_m"),
        ({"friction": -1.0}, "friction"),
        ({"workspace_low": (0.3, -0.25, 0.02)}, "workspace_low"),
        ({"workspace_low": (-0.25, -0.25, 0.0)}, "workspace_low"),
        ({"workspace_low": (-0.25, -0.25)}, "workspace_low"),
        ({"object_margin_m": 0.3}, "object_margin_m"),
        ({"min_separation_m": 0.2}, "min_separation_m"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_env_config_values_name_the_field(fields, named):
    with pytest.raises(ValidationError, match=named):
        EnvConfig(**{"task": "push", **fields})


def test_push_goal_puts_the_pusher_behind_the_block_on_the_push_line():
    """The Push goal is a configuration a push ends in: block at the goal, the pusher behind it on the
    line from the block's start, touching its back face at push height (not a far rest pose)."""
    cfg = EnvConfig(task="push", obs_mode="state")
    env = make_env(cfg)
    for seed in range(5):
        env.reset(seed=seed)
        start = env.sim_state()
        env.step(np.array([0.5, -0.5, 0.0, 0.0], dtype=np.float32))  # the goal does not depend on the step
        goal = env.goal_observation()
        pusher = goal["proprio"][:3]
        block_goal, block_start = start["target_pos"], start["block_pos"]
        line = (block_goal - block_start)[:2] / np.linalg.norm((block_goal - block_start)[:2])
        behind = block_goal[:2] - pusher[:2]
        # on the push line, on the start's side of the goal
        assert abs(line[0] * behind[1] - line[1] * behind[0]) == pytest.approx(0.0, abs=1e-6)
        assert behind @ line > 0
        gap = np.linalg.norm(behind) - cfg.block_half_size_m - cfg.ee_radius_m
        assert 0.0 < gap < 0.01  # touching the back face, not overlapping it
        assert pusher[2] == pytest.approx(max(cfg.block_half_size_m, cfg.workspace_low[2]))
        np.testing.assert_allclose(goal["state"][STATE_LAYOUT["block_pos"]], block_goal, rtol=1e-6)
