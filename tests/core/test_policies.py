"""Data-collection policies: scripted experts succeed, random exploration is smooth and rarely
succeeds, the policy mix is validated and sampled by its fractions."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.policy import OUNoiseConfig, PolicyMix
from hjepa_core.envs import make_env
from hjepa_core.policies import RandomExploration, ScriptedPush, ScriptedReach, make_policy

EPISODES = 30


def success_rate(task: str, policy_name: str, episodes: int = EPISODES, obs_mode: str = "state", **env_fields) -> float:
    env = make_env(EnvConfig(task=task, obs_mode=obs_mode, **env_fields))
    successes = 0
    for episode in range(episodes):
        obs, _ = env.reset(seed=1000 + episode)
        policy = make_policy(policy_name, env, np.random.default_rng(episode))
        policy.reset()
        truncated = False
        while not truncated:
            obs, _, _, truncated, info = env.step(policy.act(obs))
        successes += info["success"]
    env.close()
    return successes / episodes


@pytest.mark.parametrize(("task", "expert_floor"), [("reach", 0.9), ("push", 0.8)])
def test_scripted_policies_succeed_and_random_rarely_does(task, expert_floor):
    assert success_rate(task, "scripted") >= expert_floor
    assert success_rate(task, "random") <= 0.1


@pytest.mark.parametrize(("task", "expert_floor"), [("reach", 0.9), ("push", 0.8)])
def test_scripted_policies_succeed_from_pixels_env_with_three_times_the_noise(task, expert_floor):
    noisy = OUNoiseConfig(theta=0.3, sigma=0.3)  # the default scripted sigma is 0.1
    env = make_env(EnvConfig(task=task))
    successes = 0
    for episode in range(EPISODES):
        obs, _ = env.reset(seed=5000 + episode)
        policy = make_policy("scripted", env, np.random.default_rng(episode), noise=noisy)
        policy.reset()
        truncated = False
        while not truncated:
            obs, _, _, truncated, info = env.step(policy.act(obs))
        successes += info["success"]
    assert successes / EPISODES >= expert_floor


@pytest.mark.slow
@pytest.mark.parametrize(("task", "expert_floor"), [("reach", 0.9), ("push", 0.8)])
def test_scripted_policies_succeed_over_many_episodes(task, expert_floor):
    assert success_rate(task, "scripted", episodes=400) >= expert_floor
    assert success_rate(task, "random", episodes=400) <= 0.05


def test_random_exploration_is_smooth_bounded_and_seeded():
    def actions(seed: int) -> np.ndarray:
        policy = RandomExploration(PolicyMix().random_noise, np.random.default_rng(seed))
        policy.reset()
        return np.stack([policy.act() for _ in range(2000)])

    a = actions(0)
    assert a.dtype == np.float32 and a.shape == (2000, 4)
    assert a.min() >= -1.0 and a.max() <= 1.0
    lag1 = [np.corrcoef(a[:-1, i], a[1:, i])[0, 1] for i in range(4)]
    assert min(lag1) > 0.6  # white noise would give about 0
    assert a.std(axis=0).min() > 0.3  # and it does explore
    np.testing.assert_array_equal(a, actions(0))
    assert not np.array_equal(a, actions(1))


def test_make_policy_resolves_names_and_rejects_bad_ones():
    reach = make_env(EnvConfig(task="reach", obs_mode="state"))
    push = make_env(EnvConfig(task="push", obs_mode="state"))
    rng = np.random.default_rng(0)
    assert isinstance(make_policy("scripted", reach, rng), ScriptedReach)
    assert isinstance(make_policy("scripted", push, rng), ScriptedPush)
    assert isinstance(make_policy("scripted_reach", push, rng), ScriptedReach)
    assert isinstance(make_policy("random", push, rng), RandomExploration)
    with pytest.raises(ValueError, match="policy name"):
        make_policy("dance", reach, rng)
    with pytest.raises(ValueError, match="push env"):
        make_policy("scripted_push", reach, rng)


def test_scripted_noise_perturbs_actions_reproducibly():
    env = make_env(EnvConfig(task="reach", obs_mode="state"))

    def first_actions(noise: OUNoiseConfig, seed: int) -> np.ndarray:
        obs, _ = env.reset(seed=3)
        policy = make_policy("scripted", env, np.random.default_rng(seed), noise=noise)
        policy.reset()
        out = []
        for _ in range(10):
            action = policy.act(obs)
            obs, *_ = env.step(action)
            out.append(action)
        return np.stack(out)

    quiet = first_actions(OUNoiseConfig(sigma=0.0), 0)
    noisy = first_actions(OUNoiseConfig(sigma=0.2), 0)
    np.testing.assert_array_equal(quiet[:, 3], 0.0)  # without noise the gripper stays put
    assert not np.allclose(quiet, noisy)
    np.testing.assert_array_equal(noisy, first_actions(OUNoiseConfig(sigma=0.2), 0))


def test_policy_mix_samples_by_its_fractions():
    mix = PolicyMix(fractions={"random": 0.25, "scripted": 0.75, "scripted_reach": 0.0})
    rng = np.random.default_rng(0)
    draws = [mix.sample(rng) for _ in range(4000)]
    assert set(draws) == {"random", "scripted"}
    assert draws.count("random") / len(draws) == pytest.approx(0.25, abs=0.03)
    again = np.random.default_rng(0)
    assert draws[:50] == [mix.sample(again) for _ in range(50)]
    assert mix.noise_for("random") == mix.random_noise
    assert mix.noise_for("scripted_push") == mix.scripted_noise


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"fractions": {"random": 0.5, "scripted": 0.4}}, "fractions"),
        ({"fractions": {"random": 1.5, "scripted": -0.5}}, "fractions"),
        ({"fractions": {}}, "fractions"),
        ({"fractions": {"teleop": 1.0}}, "fractions"),
        ({"random_noise": {"theta": 0.0}}, "theta"),
        ({"scripted_noise": {"sigma": -0.1}}, "sigma"),
        ({"temperature": 1.0}, "temperature"),
    ],
)
def test_bad_policy_mix_values_name_the_field(fields, named):
    with pytest.raises(ValidationError, match=named):
        PolicyMix(**fields)
