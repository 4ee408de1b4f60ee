"""The trajectory store: round trip, checksums, nested fractions, what a manifest records."""

import shutil
import zipfile

import numpy as np
import pytest

from hjepa_core.configs.data import CollectSpec
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.seeds import trajectory_seed
from hjepa_core.data import CorruptShardError, collect, open_dataset, prefix_count, read_manifest
from hjepa_core.data.store import encode_shard, read_shard, sha256_file, write_shard
from hjepa_core.envs import make_env

TINY = EnvConfig(task="push", obs_mode="pixels", image_size=16, episode_steps=12)
SPEC = CollectSpec(env=TINY, trajectories=8, shard_size=3)  # shards of 3, 3, 2 trajectories


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    out = tmp_path_factory.mktemp("store") / "push"
    manifest = collect(SPEC, out)
    return out, manifest


@pytest.fixture
def copy(stored, tmp_path):
    """A private copy of the stored dataset, free to damage."""
    return shutil.copytree(stored[0], tmp_path / "copy")


def test_shard_encoding_round_trips_and_is_deterministic(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {
        "pixels": rng.integers(0, 256, (2, 5, 4, 4, 3), dtype=np.uint8),
        "actions": rng.uniform(-1, 1, (2, 4, 4)).astype(np.float32),
    }
    sha, size = write_shard(tmp_path / "a.npz", arrays, compression_level=6)
    assert encode_shard(arrays, 6) == (tmp_path / "a.npz").read_bytes()
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:  # no wall-clock timestamps inside
        assert {info.date_time for info in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    assert sha == sha256_file(tmp_path / "a.npz") and size == (tmp_path / "a.npz").stat().st_size
    back = read_shard(tmp_path / "a.npz")
    assert set(back) == set(arrays)
    for key in arrays:
        assert back[key].dtype == arrays[key].dtype
        np.testing.assert_array_equal(back[key], arrays[key])
    assert len(encode_shard(arrays, 0)) > size  # level 0 stores, 6 deflates


def test_manifest_records_spec_counts_checksums_and_only_observations_and_actions(stored):
    out, manifest = stored
    assert read_manifest(out) == manifest
    assert manifest.dataset_hash == SPEC.content_hash() and manifest.spec == SPEC
    assert manifest.trajectories == 8 and manifest.episode_steps == 12 and manifest.image_size == 16
    assert [(s.start, s.stop) for s in manifest.shards] == [(0, 3), (3, 6), (6, 8)]
    for shard in manifest.shards:
        assert sha256_file(out / shard.file) == shard.sha256
        assert (out / shard.file).stat().st_size == shard.bytes
    assert manifest.total_bytes == sum(s.bytes for s in manifest.shards)
    # nothing but observations and actions: no rewards, labels or simulator state (§VII-B)
    assert set(manifest.arrays) == {"pixels", "proprio", "actions"}
    assert set(read_shard(out / manifest.shards[0].file)) == {"pixels", "proprio", "actions"}
    assert sum(manifest.policy_counts.values()) == 8


def test_round_trip_matches_the_environment(stored):
    out, manifest = stored
    ds = open_dataset(out)
    assert (ds.num_trajectories, ds.episode_steps, ds.image_size, ds.action_dim) == (8, 12, 16, 4)
    assert ds.obs_keys == ["pixels", "proprio"]
    assert ds.observations["pixels"].shape == (8, 13, 16, 16, 3) and ds.observations["pixels"].dtype == np.uint8
    assert ds.observations["proprio"].dtype == np.float32 and ds.actions.dtype == np.float32
    assert ds.nbytes == 8 * (13 * 16 * 16 * 3 + 13 * 7 * 4 + 12 * 4 * 4)
    # replaying trajectory 4's stored actions from its seed reproduces its stored observations:
    # o_0 is the reset, and a_t (stored at t) leads from o_t to o_{t+1}
    env = make_env(TINY)
    obs, _ = env.reset(seed=trajectory_seed(SPEC.data_seed, 4))
    traj = ds[4]
    np.testing.assert_array_equal(obs["pixels"], traj["pixels"][0])
    for t in range(TINY.episode_steps):
        obs, *_ = env.step(traj["actions"][t])
        np.testing.assert_array_equal(obs["pixels"], traj["pixels"][t + 1])
        np.testing.assert_array_equal(obs["proprio"], traj["proprio"][t + 1])
    env.close()


def test_fractions_are_nested_prefixes(stored):
    out, _ = stored
    full = open_dataset(out)
    sizes = []
    for fraction in (0.25, 0.5, 1.0):
        part = open_dataset(out, fraction=fraction)
        sizes.append(part.num_trajectories)
        for key in full.observations:
            np.testing.assert_array_equal(part.observations[key], full.observations[key][: part.num_trajectories])
        np.testing.assert_array_equal(part.actions, full.actions[: part.num_trajectories])
    assert sizes == [2, 4, 8]
    assert prefix_count(0.3, 10) == 3 and prefix_count(0.01, 10) == 1 and prefix_count(0.35, 10) == 4
    with pytest.raises(ValueError, match="fraction"):
        open_dataset(out, fraction=0.0)


def test_flipped_bytes_are_caught_and_name_the_shard(copy):
    path = copy / "shard-00001.npz"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptShardError, match="shard-00001.npz.*checksum"):
        open_dataset(copy)
    # a prefix that does not need the damaged shard reads only the shards it needs
    assert open_dataset(copy, fraction=3 / 8).num_trajectories == 3


def test_truncated_and_missing_shards_are_caught_and_named(copy):
    path = copy / "shard-00002.npz"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(CorruptShardError, match="shard-00002.npz.*truncated"):
        open_dataset(copy)
    path.unlink()
    with pytest.raises(CorruptShardError, match="shard-00002.npz.*missing"):
        open_dataset(copy)


def test_an_unfinished_dataset_is_refused(copy):
    (copy / "COMPLETE").unlink()
    with pytest.raises(FileNotFoundError, match="no finished dataset"):
        open_dataset(copy)


def test_state_mode_stores_state_and_proprio(tmp_path):
    spec = CollectSpec(env=EnvConfig(task="reach", obs_mode="state", episode_steps=6), trajectories=2)
    manifest = collect(spec, tmp_path / "state")
    ds = open_dataset(tmp_path / "state")
    assert manifest.image_size is None and ds.image_size is None
    assert ds.obs_keys == ["proprio", "state"] and ds.observations["state"].shape == (2, 7, 17)
