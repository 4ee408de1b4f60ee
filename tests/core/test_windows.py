"""WindowSampler: the batch contract and its index semantics, on a tiny hand-made dataset whose
values encode (trajectory, time), so every gathered element can be traced back to its index."""

import numpy as np
import pytest
import torch

from hjepa_core.data import TrajectoryDataset, WindowSampler

N, T, H = 3, 20, 16  # trajectories, steps (actions), image side


def labelled_dataset(mode: str = "pixels") -> TrajectoryDataset:
    """Channel 0 / column 1 holds the time index, channel 1 / column 0 the trajectory index."""
    n = np.arange(N)[:, None]
    i = np.arange(T + 1)[None, :]
    proprio = np.zeros((N, T + 1, 7), np.float32)
    proprio[..., 0], proprio[..., 1] = n, i
    actions = np.zeros((N, T, 4), np.float32)
    actions[..., 0], actions[..., 1] = n, i[:, :T]
    obs = {"proprio": proprio}
    if mode == "pixels":
        pixels = np.zeros((N, T + 1, H, H, 3), np.uint8)
        pixels[..., 0] = i[..., None, None]
        pixels[..., 1] = n[..., None, None]
        obs["pixels"] = pixels
    else:
        obs["state"] = np.concatenate([proprio, 100 + proprio[..., :3]], axis=-1)
    return TrajectoryDataset(obs, actions)


def test_batch_shapes_and_dtypes_pixels_mode():
    k, R = 4, 6
    batch = WindowSampler(labelled_dataset(), frame_stack=k, horizon=R, goal_min_offset=4, seed=0).sample(32)
    assert set(batch) == {"pixels", "proprio", "actions", "goal_pixels", "goal_proprio", "goal_offset"}
    assert batch["pixels"].shape == (32, k + R, H, H, 3) and batch["pixels"].dtype == torch.uint8
    assert batch["proprio"].shape == (32, k + R, 7) and batch["proprio"].dtype == torch.float32
    assert batch["actions"].shape == (32, k + R, 4) and batch["actions"].dtype == torch.float32
    assert batch["goal_pixels"].shape == (32, k, H, H, 3) and batch["goal_pixels"].dtype == torch.uint8
    assert batch["goal_proprio"].shape == (32, k, 7)
    assert batch["goal_offset"].shape == (32,) and batch["goal_offset"].dtype == torch.int64


def test_state_mode_has_state_and_no_pixels():
    batch = WindowSampler(labelled_dataset("state"), frame_stack=2, horizon=3, goal_min_offset=3).sample(8)
    assert set(batch) == {"state", "proprio", "actions", "goal_state", "goal_proprio", "goal_offset"}
    assert batch["state"].shape == (8, 5, 10) and batch["goal_state"].shape == (8, 2, 10)


def test_index_semantics_segment_actions_and_goal():
    k, R, K = 4, 5, 6
    sampler = WindowSampler(labelled_dataset(), frame_stack=k, horizon=R, goal_min_offset=K, seed=1)
    n, t, g = sampler.sample_indices(2000)
    batch = sampler.gather(n, t, g)
    time = batch["pixels"][:, :, 0, 0, 0].long().numpy()
    # contiguous frames t-k+1 ... t+R, all from trajectory n
    np.testing.assert_array_equal(time, t[:, None] + np.arange(-k + 1, R + 1))
    assert (batch["pixels"][..., 1] == torch.from_numpy(n)[:, None, None, None]).all()
    np.testing.assert_array_equal(batch["proprio"][..., 1].numpy(), time)
    # actions[:, k-1+j] is a_{t+j}
    for j in range(R + 1):
        np.testing.assert_array_equal(batch["actions"][:, k - 1 + j, 1].numpy(), t + j)
    np.testing.assert_array_equal(batch["actions"][..., 0].numpy(), np.repeat(n[:, None], k + R, 1))
    # goal: the k-stack ending at g, same trajectory, g - t >= K, g <= T
    goal_time = batch["goal_pixels"][:, :, 0, 0, 0].long().numpy()
    np.testing.assert_array_equal(goal_time, g[:, None] + np.arange(-k + 1, 1))
    np.testing.assert_array_equal(batch["goal_proprio"][:, -1, 1].numpy(), g)
    assert (batch["goal_pixels"][..., 1] == torch.from_numpy(n)[:, None, None, None]).all()
    offset = batch["goal_offset"].numpy()
    np.testing.assert_array_equal(offset, g - t)
    assert offset.min() >= K and (t + offset).max() <= T


def test_sampled_times_cover_exactly_the_unpadded_range():
    k, R, K = 4, 5, 3
    sampler = WindowSampler(labelled_dataset(), frame_stack=k, horizon=R, goal_min_offset=K, seed=2)
    n, t, g = sampler.sample_indices(5000)
    # no frame before the start, and the last segment index t+R still has an action (<= T-1)
    assert set(t.tolist()) == set(range(k - 1, T - 1 - R + 1))
    assert set(n.tolist()) == set(range(N))
    assert g.max() == T  # the final observation o_T is a valid goal


def test_sampling_is_seeded_and_resumable():
    ds = labelled_dataset()
    a, b = WindowSampler(ds, seed=7), WindowSampler(ds, seed=7)
    first, second = a.sample(16), b.sample(16)
    assert all(torch.equal(first[key], second[key]) for key in first)
    assert not torch.equal(WindowSampler(ds, seed=8).sample(16)["actions"], first["actions"])
    state = a.state_dict()
    expected = a.sample(16)
    b.load_state_dict(state)
    assert all(torch.equal(expected[key], value) for key, value in b.sample(16).items())
    batch = next(iter(WindowSampler(ds, seed=7, batch_size=5)))
    assert batch["pixels"].shape[0] == 5


def test_bad_settings_name_the_field():
    ds = labelled_dataset()
    with pytest.raises(ValueError, match="frame_stack"):
        WindowSampler(ds, frame_stack=0)
    with pytest.raises(ValueError, match="episode_steps=20"):
        WindowSampler(ds, frame_stack=4, horizon=17)
    with pytest.raises(ValueError, match="goal_min_offset"):
        WindowSampler(ds, frame_stack=4, horizon=2, goal_min_offset=18)


def test_dataset_rejects_mismatched_arrays():
    with pytest.raises(ValueError, match="proprio"):
        TrajectoryDataset({"proprio": np.zeros((2, 5, 7), np.float32)}, np.zeros((2, 5, 4), np.float32))
