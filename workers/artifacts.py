"""The artifact store: content-addressed directories, published atomically with a completion marker.

Every stage output (a dataset, a checkpoint, an evaluation) is one directory addressed by a key
`{kind}/{content_key}`, where the content key is the hash of the spec that determines it. A
directory counts as *complete* only when it holds `_COMPLETE`, a JSON marker with the sha256 and
size of every file, and it only ever appears at its final place by one atomic rename. So a job
killed half-way leaves nothing that looks finished, and a retried job that finds the completed
output simply returns it (idempotent stages under at-least-once delivery).

Layout under the root (the root must be reachable from every node that runs stages):

    {kind}/{key}/...          completed artifacts (each holds _COMPLETE)
    _staging/{kind}/{key}/    work that must survive a retry: collection shards, training checkpoints
    _tmp/                     private scratch directories of one-shot writers

The interface (`ArtifactStore`) is small on purpose: a bucket backend implements the same methods,
materialising `open_dir` into a local cache and uploading on `publish`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import uuid
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

from hjepa_core.data.store import sha256_file

MARKER = "_COMPLETE"
STAGING_DIR = "_staging"
TMP_DIR = "_tmp"
_RESERVED = {STAGING_DIR, TMP_DIR}
_SEGMENT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class ArtifactError(Exception):
    """Base of the store's errors."""


class IncompleteArtifact(ArtifactError, FileNotFoundError):
    """The key has no completed artifact (missing, or half-written without a marker)."""


class ChecksumMismatch(ArtifactError):
    """A completed artifact's files no longer match the checksums in its marker."""


def artifact_key(kind: str, content_key: str) -> str:
    """The store key `{kind}/{content_key}`; both parts must be plain path segments."""
    key = f"{kind}/{content_key}"
    _validate_key(key)
    return key


def _validate_key(key: str) -> list[str]:
    parts = key.split("/")
    if len(parts) < 2 or any(not _SEGMENT.match(p) for p in parts) or parts[0] in _RESERVED:
        raise ValueError(
            f"artifact key must look like 'kind/content_key' (letters, digits, '._-'; "
            f"not starting with {sorted(_RESERVED)}), got {key!r}"
        )
    return parts


@dataclass(frozen=True)
class Completion:
    """The content of a `_COMPLETE` marker."""

    key: str
    files: dict[str, dict[str, Any]]  # relative path -> {"sha256": hex, "bytes": int}
    bytes: int
    sha256: str  # digest over the sorted (path, sha256) pairs: one checksum for the directory
    created_at: str
    meta: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "files": self.files,
            "bytes": self.bytes,
            "sha256": self.sha256,
            "created_at": self.created_at,
            "meta": self.meta,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Completion:
        return cls(
            key=data["key"],
            files=data["files"],
            bytes=int(data["bytes"]),
            sha256=data["sha256"],
            created_at=data["created_at"],
            meta=data.get("meta", {}),
        )


def directory_checksums(directory: Path) -> dict[str, dict[str, Any]]:
    """sha256 and size of every regular file below `directory` (the marker excluded)."""
    directory = Path(directory)
    files = {}
    for path in sorted(directory.rglob("*")):
        rel = path.relative_to(directory).as_posix()
        if path.is_file() and rel != MARKER:
            files[rel] = {"sha256": sha256_file(path), "bytes": path.stat().st_size}
    return files


def _directory_digest(files: dict[str, dict[str, Any]]) -> str:
    digest = hashlib.sha256()
    for rel in sorted(files):
        digest.update(f"{rel}\0{files[rel]['sha256']}\n".encode())
    return digest.hexdigest()


class ArtifactStore(ABC):
    """What stages and the scheduler need from an artifact store."""

    uri: str

    @abstractmethod
    def exists(self, key: str) -> bool:
        """True when the key holds a completed artifact (its marker is present and readable)."""

    @abstractmethod
    def completion(self, key: str) -> Completion:
        """The marker of a completed artifact; IncompleteArtifact otherwise."""

    @abstractmethod
    def open_dir(self, key: str, verify: bool = False) -> Path:
        """A local directory holding the completed artifact (checksums re-checked if `verify`)."""

    @abstractmethod
    def staging(self, key: str) -> Path:
        """A persistent work directory for `key` that survives a retried job until published."""

    @abstractmethod
    def mark(self, key: str) -> bool:
        """Leave the mark `key` (an empty entry, never published). True if this call made it;
        False if it was there already (an earlier attempt of the same work left it)."""

    @abstractmethod
    def unmark(self, key: str) -> None:
        """Remove the mark `key` if it is there (the work it marked is published)."""

    @abstractmethod
    def publish(self, key: str, source: Path, meta: dict[str, Any] | None = None) -> Completion:
        """Checksum `source`, write its marker and move it into place atomically. If the key is
        already complete (a retry, or a concurrent duplicate won), `source` is discarded and the
        existing completion returned."""

    def uri_for(self, key: str) -> str:
        _validate_key(key)
        return f"{self.uri.rstrip('/')}/{key}"

    @contextmanager
    def writer(self, key: str, meta: dict[str, Any] | None = None) -> Iterator[Path]:
        """A fresh scratch directory, published under `key` when the block succeeds and removed
        when it raises. For outputs made in one go (an evaluation); use `staging` for outputs made
        in resumable steps."""
        scratch = self._scratch_dir(key)
        try:
            yield scratch
        except BaseException:
            shutil.rmtree(scratch, ignore_errors=True)
            raise
        self.publish(key, scratch, meta)

    @abstractmethod
    def _scratch_dir(self, key: str) -> Path: ...


class LocalArtifactStore(ArtifactStore):
    """A folder (local disk or a shared mount every node sees)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).expanduser().resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.uri = self.root.as_uri()

    def __repr__(self) -> str:
        return f"LocalArtifactStore({str(self.root)!r})"

    def path(self, key: str) -> Path:
        """Where the completed artifact lives (whether or not it is complete yet)."""
        return self.root.joinpath(*_validate_key(key))

    def exists(self, key: str) -> bool:
        try:
            self.completion(key)
        except IncompleteArtifact:
            return False
        return True

    def completion(self, key: str) -> Completion:
        marker = self.path(key) / MARKER
        try:
            return Completion.from_json(json.loads(marker.read_text()))
        except (FileNotFoundError, NotADirectoryError) as e:
            raise IncompleteArtifact(f"no completed artifact at {key!r} ({self.uri})") from e
        except (ValueError, KeyError, TypeError) as e:  # a marker that cannot be read counts as none
            raise IncompleteArtifact(f"unreadable completion marker for {key!r}: {e}") from e

    def open_dir(self, key: str, verify: bool = False) -> Path:
        completion = self.completion(key)
        directory = self.path(key)
        if verify:
            found = directory_checksums(directory)
            changed = sorted(
                rel for rel in set(found) | set(completion.files) if found.get(rel) != completion.files.get(rel)
            )
            if changed:
                raise ChecksumMismatch(f"artifact {key!r} changed since completion: {changed}")
        return directory

    def staging(self, key: str) -> Path:
        directory = self._staging_path(key)
        directory.mkdir(parents=True, exist_ok=True)
        return directory

    def mark(self, key: str) -> bool:
        directory = self._staging_path(key)
        directory.parent.mkdir(parents=True, exist_ok=True)
        try:
            directory.mkdir()  # atomic: of two concurrent deliveries, one makes it
        except FileExistsError:
            return False
        return True

    def unmark(self, key: str) -> None:
        with suppress(FileNotFoundError):
            self._staging_path(key).rmdir()

    def _staging_path(self, key: str) -> Path:
        return self.root / STAGING_DIR / Path(*_validate_key(key))

    def _scratch_dir(self, key: str) -> Path:
        name = "-".join(_validate_key(key)) + "-" + uuid.uuid4().hex[:12]
        directory = self.root / TMP_DIR / name
        directory.mkdir(parents=True)
        return directory

    def publish(self, key: str, source: Path, meta: dict[str, Any] | None = None) -> Completion:
        source = Path(source)
        if self.exists(key):
            shutil.rmtree(source, ignore_errors=True)
            return self.completion(key)
        if not source.is_dir():
            raise ArtifactError(f"cannot publish {key!r}: {source} is not a directory")
        files = directory_checksums(source)
        completion = Completion(
            key=key,
            files=files,
            bytes=sum(f["bytes"] for f in files.values()),
            sha256=_directory_digest(files),
            created_at=datetime.now(timezone.utc).isoformat(),
            meta=dict(meta or {}),
        )
        _write_durably(source / MARKER, json.dumps(completion.to_json(), indent=1, sort_keys=True))
        final = self.path(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                os.rename(source, final)  # atomic on one filesystem; fails if `final` is non-empty
                return completion
            except OSError:
                if self.exists(key):  # a concurrent duplicate of this job finished first
                    shutil.rmtree(source, ignore_errors=True)
                    return self.completion(key)
                self._discard(final)  # a leftover without a marker: never complete, safe to drop
        raise ArtifactError(f"could not move {source} into place at {final}")

    def _discard(self, directory: Path) -> None:
        if not directory.exists():
            return
        trash = self.root / TMP_DIR / f"discard-{uuid.uuid4().hex[:12]}"
        trash.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(directory, trash)
        except FileNotFoundError:
            return
        shutil.rmtree(trash, ignore_errors=True)


def _write_durably(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def open_store(uri: str | Path) -> ArtifactStore:
    """The store for a URI: `file:///abs/path` or a plain path (a bucket scheme can be added here)."""
    if isinstance(uri, Path):
        return LocalArtifactStore(uri)
    parsed = urlparse(uri)
    if parsed.scheme in ("", "file"):
        if parsed.scheme == "file" and parsed.netloc not in ("", "localhost"):
            raise ValueError(f"artifact root {uri!r}: file URIs must be absolute (file:///path)")
        return LocalArtifactStore(unquote(parsed.path) if parsed.scheme == "file" else uri)
    raise ValueError(f"artifact root {uri!r}: unsupported scheme {parsed.scheme!r} (use file:// or a path)")
