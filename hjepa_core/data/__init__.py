"""Trajectory data: collection into a sharded, checksummed store; loading; training windows.

    manifest = collect(spec, out)                  # resumable, idempotent; one shard per worker task
    dataset = open_dataset(out, fraction=0.25)     # first ceil(0.25 N) trajectories, verified
    batch = WindowSampler(dataset, frame_stack=4, horizon=8, goal_min_offset=4, seed=0).sample(128)

Store layout: store.py; batch contract: windows.py.
"""

from hjepa_core.configs.data import CollectSpec, DataConfig
from hjepa_core.data.collect import collect, collect_shard, finalize, policy_name, shard_count
from hjepa_core.data.dataset import TrajectoryDataset, open_dataset, prefix_count
from hjepa_core.data.store import (
    CorruptShardError,
    Manifest,
    ShardInfo,
    dataset_dir,
    default_data_root,
    read_manifest,
    summary,
)
from hjepa_core.data.windows import WindowSampler

__all__ = [
    "CollectSpec",
    "CorruptShardError",
    "DataConfig",
    "Manifest",
    "ShardInfo",
    "TrajectoryDataset",
    "WindowSampler",
    "collect",
    "collect_shard",
    "dataset_dir",
    "default_data_root",
    "finalize",
    "open_dataset",
    "policy_name",
    "prefix_count",
    "read_manifest",
    "shard_count",
    "summary",
]
