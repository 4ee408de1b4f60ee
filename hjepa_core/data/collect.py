"""Trajectory collection into the store: one shard is one unit of work, the manifest comes last.

Trajectory i resets the env and seeds its policy's rng with `seeds.trajectory_seed(data_seed, i)`
and runs exactly `episode_steps` actions, so its arrays depend on (spec, i) only: not on the shard
size, the shard order or the worker that collects it. Its policy is picked deterministically from
the mix by a low-discrepancy sequence (`policy_name`), so every prefix of the dataset (every data
fraction) holds the mix's proportions as closely as its size allows, not just in expectation.

`collect` is resumable and idempotent: finished, checksum-valid shards are kept; a partial shard
(a temp file, or a shard file without its info file, or one failing its checksum) is redone; a
finished dataset with the same spec is returned as it is.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
from pydantic import ValidationError
from tqdm import tqdm

from hjepa_core.configs.data import CollectSpec
from hjepa_core.configs.policy import PolicyMix
from hjepa_core.configs.seeds import trajectory_seed
from hjepa_core.data.store import (
    ACTIONS_KEY,
    COMPLETE_MARKER,
    MANIFEST_FILE,
    SHARD_PREFIX,
    SPEC_FILE,
    ArrayInfo,
    Manifest,
    ShardInfo,
    is_complete,
    read_manifest,
    remove_temp_files,
    shard_file_name,
    shard_info_name,
    shard_is_valid,
    write_atomic,
    write_model,
    write_shard,
)
from hjepa_core.envs import make_env
from hjepa_core.envs.tabletop import TabletopEnv
from hjepa_core.policies import make_policy

_GOLDEN_FRACTION = (math.sqrt(5.0) - 1.0) / 2.0  # Weyl sequence step: the most even spread of (i * step) mod 1


def shard_count(spec: CollectSpec) -> int:
    return spec.shard_count


def policy_name(mix: PolicyMix, index: int) -> str:
    """The policy that collects trajectory `index`: u_i = ((i + 1/2) x golden ratio) mod 1 is
    mapped through the cumulative fractions (names in `mix.names()` order). Every prefix of n
    trajectories then holds each policy's share up to a discrepancy of O(log n)."""
    names = mix.names()
    cumulative = np.cumsum([mix.fractions[name] for name in names])
    u = ((index + 0.5) * _GOLDEN_FRACTION) % 1.0
    return names[min(int(np.searchsorted(cumulative / cumulative[-1], u, side="right")), len(names) - 1)]


def array_layout(env: TabletopEnv, episode_steps: int) -> dict[str, ArrayInfo]:
    """Per-trajectory dtype and shape of every stored array: observations o_0..o_T, actions a_0..a_{T-1}."""
    layout = {
        key: ArrayInfo(dtype=np.dtype(space.dtype).name, shape=[episode_steps + 1, *space.shape])
        for key, space in env.observation_space.spaces.items()
    }
    layout[ACTIONS_KEY] = ArrayInfo(
        dtype=np.dtype(env.action_space.dtype).name, shape=[episode_steps, *env.action_space.shape]
    )
    return layout


def collect_trajectory(env: TabletopEnv, spec: CollectSpec, index: int, out: dict[str, np.ndarray]) -> None:
    """Run trajectory `index` in `env`, writing o_0..o_T and a_0..a_{T-1} into the row views `out`."""
    seed = trajectory_seed(spec.data_seed, index)
    name = policy_name(spec.policy_mix, index)
    policy = make_policy(name, env, np.random.default_rng(seed), noise=spec.policy_mix.noise_for(name))
    obs, _ = env.reset(seed=seed)
    policy.reset()
    for step in range(spec.episode_steps):
        action = policy.act(obs)
        for key, value in obs.items():
            out[key][step] = value
        out[ACTIONS_KEY][step] = action
        obs, *_ = env.step(action)
    for key, value in obs.items():
        out[key][spec.episode_steps] = value


def collect_shard(
    spec: CollectSpec, index: int, out: Path, on_trajectory: Callable[[], object] | None = None
) -> ShardInfo:
    """Collect shard `index` of `spec` into the dataset dir `out` (one unit of work for a worker).
    A shard that is already finished and checksum-valid is returned untouched."""
    out = Path(out)
    trajectories = spec.shard_range(index)
    claim_directory(spec, out)
    if (done := finished_shard(spec, index, out)) is not None:
        return done
    envs = {task: make_env(spec.env_for(task)) for task in dict.fromkeys(spec.task_of(i) for i in trajectories)}
    try:
        layout = array_layout(next(iter(envs.values())), spec.episode_steps)  # one layout: the tasks share a scene
        arrays = {key: np.empty((len(trajectories), *a.shape), np.dtype(a.dtype)) for key, a in layout.items()}
        for row, i in enumerate(trajectories):
            collect_trajectory(envs[spec.task_of(i)], spec, i, {key: array[row] for key, array in arrays.items()})
            if on_trajectory is not None:
                on_trajectory()
    finally:
        for env in envs.values():
            env.close()
    # The shard file first, its info file second: a crash in between leaves a shard without info,
    # which counts as partial and is redone.
    sha256, size = write_shard(out / shard_file_name(index), arrays, spec.compression_level)
    info = ShardInfo(
        index=index,
        start=trajectories.start,
        stop=trajectories.stop,
        file=shard_file_name(index),
        sha256=sha256,
        bytes=size,
    )
    write_model(out / shard_info_name(index), info)
    return info


def finished_shard(spec: CollectSpec, index: int, out: Path) -> ShardInfo | None:
    """The info of shard `index` if it is finished: info file present and matching the spec's
    trajectory range, shard file present with the recorded size and sha256. Else None."""
    path = Path(out) / shard_info_name(index)
    try:
        info = ShardInfo.model_validate_json(path.read_text())
    except (FileNotFoundError, ValidationError):
        return None
    expected = spec.shard_range(index)
    if (info.index, info.start, info.stop) != (index, expected.start, expected.stop):
        return None
    return info if shard_is_valid(Path(out) / info.file, info) else None


def claim_directory(spec: CollectSpec, out: Path) -> None:
    """Create the dataset dir and record its spec; refuse a dir that holds another dataset."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / SPEC_FILE
    if path.is_file():
        existing = CollectSpec.model_validate_json(path.read_text())
        if existing.content_hash() != spec.content_hash():
            raise ValueError(
                f"{out} holds dataset {existing.content_hash()}, not {spec.content_hash()}: "
                "use another directory (e.g. store.dataset_dir(root, spec))"
            )
    else:
        write_model(path, spec)


def finalize(spec: CollectSpec, out: Path) -> Manifest:
    """Write the manifest and the completion marker once every shard is finished; returns the
    manifest. Leftover temp files of interrupted shard writes are removed."""
    out = Path(out)
    if is_complete(out):
        manifest = read_manifest(out)
        if manifest.dataset_hash != spec.content_hash():
            raise ValueError(f"{out} holds dataset {manifest.dataset_hash}, not {spec.content_hash()}")
        return manifest
    claim_directory(spec, out)
    shards = [finished_shard(spec, i, out) for i in range(spec.shard_count)]
    missing = [i for i, info in enumerate(shards) if info is None]
    if missing:
        raise FileNotFoundError(f"{out}: shards {missing} are not finished; collect them before finalize")
    env = make_env(spec.env)
    try:
        layout = array_layout(env, spec.episode_steps)
    finally:
        env.close()
    obs_keys = sorted(set(layout) - {ACTIONS_KEY})
    manifest = Manifest(
        dataset_hash=spec.content_hash(),
        spec=spec,
        trajectories=spec.trajectories,
        episode_steps=spec.episode_steps,
        obs_keys=obs_keys,
        arrays=layout,
        action_dim=layout[ACTIONS_KEY].shape[-1],
        image_size=spec.env.image_size if "pixels" in obs_keys else None,
        policy_counts=dict(sorted(Counter(policy_name(spec.policy_mix, i) for i in range(spec.trajectories)).items())),
        shards=shards,
        total_bytes=sum(info.bytes for info in shards),
    )
    write_model(out / MANIFEST_FILE, manifest)
    write_atomic(out / COMPLETE_MARKER, (manifest.content_hash() + "\n").encode())
    # Only shard leftovers: a concurrent finalize's manifest temp file must survive. A duplicate
    # worker still writing a shard now fails its rename; its retry finds the shard done.
    remove_temp_files(out, prefix=SHARD_PREFIX)
    return manifest


def collect(
    spec: CollectSpec, out: Path, shards: Iterable[int] | None = None, progress: bool = False
) -> Manifest | None:
    """Collect `spec` into the dataset dir `out` and return its manifest.

    `shards` restricts the work to some shard indices; the manifest is written (and returned)
    whenever all shards are finished afterwards, else None is returned. A finished dataset with
    the same spec is returned without work; finished shards are kept, partial ones redone."""
    out = Path(out)
    if is_complete(out):
        return finalize(spec, out)
    indices = range(spec.shard_count) if shards is None else sorted(set(shards))
    for i in indices:
        spec.shard_range(i)  # validates the index before any work starts
    claim_directory(spec, out)
    todo = [i for i in indices if finished_shard(spec, i, out) is None]
    with tqdm(
        total=sum(len(spec.shard_range(i)) for i in todo),
        disable=not progress,
        unit="traj",
        desc=f"collect {'+'.join(spec.task_names)} {spec.content_hash()}",
    ) as bar:
        for i in todo:
            collect_shard(spec, i, out, on_trajectory=bar.update)
    if all(finished_shard(spec, i, out) is not None for i in range(spec.shard_count)):
        return finalize(spec, out)
    return None
