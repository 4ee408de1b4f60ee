"""A trajectory dataset in memory, and `open_dataset`, which loads a stored one.

At CPU scale the whole dataset is held in RAM: a 64x64 pixels trajectory of T = 100 steps is
101 frames x 12 KiB = 1.2 MiB (plus 3 KiB of proprio and 1.6 KiB of actions), so 1 000 trajectories
take about 1.2 GiB. `TrajectoryDataset.nbytes` reports the exact figure. Loading fills preallocated
arrays shard by shard, so the peak is the dataset plus one shard.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hjepa_core.data.store import ACTIONS_KEY, CorruptShardError, Manifest, read_manifest, read_shard

PIXELS_KEY = "pixels"
_FRACTION_TOLERANCE = 1e-9  # so that 0.3 x 10 counts as 3 trajectories, not ceil(3.0000000000000004) = 4


def prefix_count(fraction: float, total: int) -> int:
    """How many trajectories a data fraction keeps: ceil(fraction x total), at least 1.
    Fractions are nested prefixes of one dataset, so 25% is the first quarter of 50%."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    return max(1, min(total, math.ceil(fraction * total - _FRACTION_TOLERANCE)))


class TrajectoryDataset:
    """N trajectories of T steps. `observations[key]` is [N, T+1, ...] (o_0 ... o_T) and
    `actions` is [N, T, action_dim] (a_t taken after observing o_t)."""

    def __init__(
        self,
        observations: dict[str, np.ndarray],
        actions: np.ndarray,
        manifest: Manifest | None = None,
    ) -> None:
        if not observations:
            raise ValueError("observations must hold at least one key (pixels, state, proprio)")
        if actions.ndim != 3:
            raise ValueError(f"actions must be [N, T, action_dim], got shape {actions.shape}")
        n, steps = actions.shape[:2]
        for key, array in observations.items():
            if array.shape[:2] != (n, steps + 1):
                raise ValueError(
                    f"observations[{key!r}] must be [N={n}, T+1={steps + 1}, ...] to match actions, "
                    f"got shape {array.shape}"
                )
        self.observations = dict(sorted(observations.items()))
        self.actions = actions
        self.manifest = manifest

    @property
    def num_trajectories(self) -> int:
        return self.actions.shape[0]

    @property
    def episode_steps(self) -> int:
        return self.actions.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]

    @property
    def obs_keys(self) -> list[str]:
        return list(self.observations)

    @property
    def image_size(self) -> int | None:
        pixels = self.observations.get(PIXELS_KEY)
        return None if pixels is None else pixels.shape[2]

    @property
    def nbytes(self) -> int:
        return self.actions.nbytes + sum(a.nbytes for a in self.observations.values())

    def __len__(self) -> int:
        return self.num_trajectories

    def trajectory(self, i: int) -> dict[str, np.ndarray]:
        """Trajectory i's arrays: each observation key [T+1, ...] and `actions` [T, action_dim]."""
        return {**{k: v[i] for k, v in self.observations.items()}, ACTIONS_KEY: self.actions[i]}

    __getitem__ = trajectory

    def __repr__(self) -> str:
        shapes = ", ".join(f"{k}{tuple(v.shape)}" for k, v in self.observations.items())
        return f"TrajectoryDataset({shapes}, actions{tuple(self.actions.shape)}, {self.nbytes / 2**20:.1f} MiB)"


def open_dataset(path: Path, fraction: float = 1.0, verify: bool = True) -> TrajectoryDataset:
    """Load the first ceil(fraction x N) trajectories of the finished dataset at `path` into memory.

    Only the shards covering that prefix are read. With `verify` each one's size and sha256 are
    checked against the manifest; a truncated or corrupted shard raises CorruptShardError naming it.
    """
    manifest = read_manifest(Path(path))
    keep = prefix_count(fraction, manifest.trajectories)
    buffers = {
        key: np.empty((keep, *info.shape), dtype=np.dtype(info.dtype)) for key, info in manifest.arrays.items()
    }
    for shard in manifest.shards:
        if shard.start >= keep:
            break
        arrays = read_shard(Path(path) / shard.file, shard if verify else None)
        _check_shard_layout(shard.file, arrays, manifest, shard.count)
        stop = min(shard.stop, keep)
        for key, buffer in buffers.items():
            buffer[shard.start : stop] = arrays[key][: stop - shard.start]
    actions = buffers.pop(ACTIONS_KEY)
    return TrajectoryDataset(buffers, actions, manifest)


def _check_shard_layout(name: str, arrays: dict[str, np.ndarray], manifest: Manifest, count: int) -> None:
    """A shard must hold exactly the manifest's arrays, with its trajectory count (checksums cannot
    catch a shard that was written wrong, only one that changed afterwards)."""
    if set(arrays) != set(manifest.arrays):
        raise CorruptShardError(f"shard {name} holds arrays {sorted(arrays)}, manifest says {sorted(manifest.arrays)}")
    for key, info in manifest.arrays.items():
        expected = (count, *info.shape)
        if arrays[key].shape != expected or arrays[key].dtype != np.dtype(info.dtype):
            raise CorruptShardError(
                f"shard {name}: {key} is {arrays[key].dtype}{arrays[key].shape}, manifest says {info.dtype}{expected}"
            )
