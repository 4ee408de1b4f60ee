"""The on-disk trajectory store: shard files, their checksums, the manifest, the completion marker.

A dataset is one directory (named for its task and collection spec hash, see `dataset_dir`):

    spec.json              the CollectSpec, written first so concurrent shard writers agree on it
    shard-00000.npz        trajectories [0, shard_size): one array per observation key + `actions`
    shard-00000.json       its ShardInfo (trajectory range, sha256, bytes), written after the .npz
    ...
    manifest.json          the Manifest, written once every shard exists
    COMPLETE               the completion marker, written last

Shard arrays: each observation key (`pixels` uint8 [n, T+1, H, W, 3], `proprio` float32 [n, T+1, 7],
or `state` float32 [n, T+1, S]) holds o_0 ... o_T, and `actions` float32 [n, T, 4] holds a_0 ... a_{T-1}
(a_t is the action taken after observing o_t). Nothing else is stored: no rewards, no labels, no
simulator state (paper §VII-B).

Every file is written to a unique temp name and renamed into place, so a reader never sees a partial
file under a final name. Shard files are zip archives in `.npz` layout written with a fixed timestamp,
so the same arrays always give the same bytes and the same sha256 (the manifest of a resumed
collection equals that of an uninterrupted one).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import uuid
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.data import CollectSpec

FORMAT = "hjepa-trajectories/1"
ACTIONS_KEY = "actions"
SPEC_FILE = "spec.json"
MANIFEST_FILE = "manifest.json"
COMPLETE_MARKER = "COMPLETE"
TEMP_TAG = ".tmp-"  # temp files are `.NAME.tmp-<unique>`, hidden and never mistaken for finished ones
DATA_DIR_ENV = "HJEPA_DATA_DIR"  # the service's data dir (service/settings.py); datasets live in its `data/`
DEFAULT_DATA_DIR = Path(".hjepa")
DATASETS_SUBDIR = "data"
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # fixed member timestamp: identical arrays give identical bytes
_HASH_CHUNK = 1 << 20


class CorruptShardError(RuntimeError):
    """A shard is missing, truncated or fails its checksum; the message names the shard file."""


class ShardInfo(StrictModel):
    """One finished shard: which trajectories it holds and the checksum of its file."""

    index: int = Field(ge=0)
    start: int = Field(ge=0, description="first trajectory index (inclusive)")
    stop: int = Field(ge=1, description="one past the last trajectory index")
    file: str
    sha256: str
    bytes: int = Field(ge=0)

    @property
    def count(self) -> int:
        return self.stop - self.start


class ArrayInfo(StrictModel):
    """dtype and per-trajectory shape of one stored array."""

    dtype: str
    shape: list[int]


class Manifest(StrictModel):
    """What a finished dataset holds. Contains no timestamps or timings, so it is a pure function of
    the spec and the data: its `content_hash()` is equal for equal datasets."""

    format: Literal["hjepa-trajectories/1"] = FORMAT  # a reader refuses a layout it does not know
    dataset_hash: str = Field(description="content hash of `spec`; names the dataset")
    spec: CollectSpec
    trajectories: int
    episode_steps: int
    obs_keys: list[str]
    arrays: dict[str, ArrayInfo]
    action_dim: int
    image_size: int | None = Field(description="pixel side length; None in state mode")
    policy_counts: dict[str, int]
    shards: list[ShardInfo]
    total_bytes: int

    @property
    def bytes_per_trajectory(self) -> float:
        return self.total_bytes / self.trajectories


# ---------------------------------------------------------------- paths


def default_data_root() -> Path:
    """The local dataset root: `$HJEPA_DATA_DIR/data`, else `./.hjepa/data`."""
    return Path(os.environ.get(DATA_DIR_ENV) or DEFAULT_DATA_DIR) / DATASETS_SUBDIR


def dataset_dir(root: Path, spec: CollectSpec) -> Path:
    """Where the dataset of `spec` lives under a root: `ROOT/TASK-HASH`, one directory per spec hash."""
    return Path(root) / f"{'+'.join(spec.task_names)}-{spec.content_hash()}"


SHARD_PREFIX = "shard-"


def shard_file_name(index: int) -> str:
    return f"{SHARD_PREFIX}{index:05d}.npz"


def shard_info_name(index: int) -> str:
    return f"{SHARD_PREFIX}{index:05d}.json"


# ---------------------------------------------------------------- atomic writes


def _temp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}{TEMP_TAG}{os.getpid()}-{uuid.uuid4().hex[:8]}")


def write_atomic(path: Path, data: bytes) -> None:
    """Write to a unique temp file, fsync, rename over `path`: readers see all of it or nothing."""
    tmp = _temp_path(path)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_model(path: Path, model: StrictModel) -> None:
    write_atomic(path, (json.dumps(model.model_dump(mode="json"), indent=2, sort_keys=True) + "\n").encode())


def remove_temp_files(directory: Path, prefix: str = "") -> list[Path]:
    """Delete leftovers of interrupted writes (`.NAME.tmp-*` with NAME starting with `prefix`);
    returns what it removed."""
    removed = [p for p in Path(directory).glob(f".{prefix}*{TEMP_TAG}*") if p.is_file()]
    for p in removed:
        p.unlink(missing_ok=True)
    return removed


# ---------------------------------------------------------------- shard files


def sha256_file(path: Path) -> str:
    """The hex SHA-256 of a file, read a chunk at a time (shards here, every artifact file in `workers`)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def encode_shard(arrays: Mapping[str, np.ndarray], compression_level: int) -> bytes:
    """The `.npz` bytes of `arrays`, deterministic: sorted members, fixed timestamps.
    `compression_level` 0 stores uncompressed, 1..9 deflates (zlib level)."""
    method = zipfile.ZIP_STORED if compression_level == 0 else zipfile.ZIP_DEFLATED
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=method, compresslevel=compression_level or None) as zf:
        for key in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_EPOCH)
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getbuffer(), compress_type=method, compresslevel=compression_level or None)
    return buffer.getvalue()


def write_shard(path: Path, arrays: Mapping[str, np.ndarray], compression_level: int) -> tuple[str, int]:
    """Write one shard file atomically; returns (sha256, bytes) of what was written."""
    data = encode_shard(arrays, compression_level)
    write_atomic(Path(path), data)
    return hashlib.sha256(data).hexdigest(), len(data)


def read_shard(path: Path, info: ShardInfo | None = None) -> dict[str, np.ndarray]:
    """Load one shard's arrays. With `info`, its size and sha256 are checked first, so a truncated
    or corrupted file raises CorruptShardError naming it instead of being used."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CorruptShardError(f"shard {path.name} is missing from {path.parent}") from None
    if info is not None:
        if len(data) != info.bytes:
            raise CorruptShardError(
                f"shard {path.name} is truncated or resized: {len(data)} bytes, manifest says {info.bytes}"
            )
        if (actual := hashlib.sha256(data).hexdigest()) != info.sha256:
            raise CorruptShardError(f"shard {path.name} fails its checksum: sha256 {actual}, expected {info.sha256}")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {key: npz[key] for key in npz.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise CorruptShardError(f"shard {path.name} cannot be read: {err}") from err


def shard_is_valid(path: Path, info: ShardInfo) -> bool:
    """A finished shard: the file exists with the recorded size and sha256."""
    path = Path(path)
    return path.is_file() and path.stat().st_size == info.bytes and sha256_file(path) == info.sha256


# ---------------------------------------------------------------- manifest


def read_manifest(directory: Path) -> Manifest:
    """The manifest of a finished dataset; a directory without the completion marker is refused."""
    directory = Path(directory)
    if not (directory / COMPLETE_MARKER).is_file():
        raise FileNotFoundError(f"{directory} holds no finished dataset (no {COMPLETE_MARKER} marker)")
    return Manifest.model_validate_json((directory / MANIFEST_FILE).read_text())


def is_complete(directory: Path) -> bool:
    return (Path(directory) / COMPLETE_MARKER).is_file()


def summary(manifest: Manifest, directory: Path | None = None) -> str:
    """A few human-readable lines describing a dataset (printed by `hjepa collect` and the demo)."""
    spec = manifest.spec

    def layout(key: str) -> str:
        return f"{key} {manifest.arrays[key].dtype}{tuple(manifest.arrays[key].shape)}"

    arrays = ", ".join(layout(key) for key in [*manifest.obs_keys, ACTIONS_KEY])
    policies = ", ".join(f"{name} {n}" for name, n in sorted(manifest.policy_counts.items()))
    shards = f"{len(manifest.shards)} shard{'' if len(manifest.shards) == 1 else 's'}"
    size = f"{manifest.total_bytes / 2**20:.2f} MiB ({manifest.bytes_per_trajectory / 1024:.1f} KiB per trajectory)"
    lines = [
        f"dataset {manifest.dataset_hash}" + (f"  ({directory})" if directory is not None else ""),
        f"  task {'+'.join(spec.task_names)}, {manifest.trajectories} trajectories x {manifest.episode_steps} steps, "
        f"data seed {spec.data_seed}",
        f"  per trajectory: {arrays}",
        f"  policies: {policies}",
        f"  {shards}, {size}",
    ]
    return "\n".join(lines)
