"""The artifact store: completion markers, atomic publication, idempotent retries, checksums."""

import json
import threading

import pytest

from hjepa_core.data.store import sha256_file
from workers.artifacts import (
    MARKER,
    ChecksumMismatch,
    IncompleteArtifact,
    LocalArtifactStore,
    artifact_key,
    open_store,
)


@pytest.fixture
def store(tmp_path):
    return LocalArtifactStore(tmp_path / "artifacts")


def write_files(directory, files):
    for rel, content in files.items():
        path = directory / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)


def test_published_directory_is_complete_with_checksums_and_sizes(store):
    key = artifact_key("dataset", "abc123")
    with store.writer(key, meta={"trajectories": 4}) as out:
        write_files(out, {"shard-0.npz": b"x" * 10, "sub/manifest.json": b"{}"})
        assert not store.exists(key)  # nothing visible before the block ends
    assert store.exists(key)
    directory = store.open_dir(key, verify=True)
    assert directory == store.path(key)
    marker = json.loads((directory / MARKER).read_text())
    assert marker["files"]["shard-0.npz"] == {"sha256": sha256_file(directory / "shard-0.npz"), "bytes": 10}
    assert marker["files"]["sub/manifest.json"]["bytes"] == 2
    assert marker["bytes"] == 12 and marker["meta"] == {"trajectories": 4}
    assert store.completion(key).sha256 == marker["sha256"]
    assert store.uri_for(key) == store.uri + "/dataset/abc123"


def test_half_written_directory_without_marker_is_not_complete(store):
    key = "checkpoint/deadbeef"
    final = store.path(key)
    write_files(final, {"final.pt": b"half"})  # e.g. a crash in a naive copy
    assert not store.exists(key)
    with pytest.raises(IncompleteArtifact):
        store.open_dir(key)
    (final / MARKER).write_text("{not json")  # a torn marker does not count either
    assert not store.exists(key)
    # a later publish replaces the leftover
    source = store.staging(key)
    write_files(source, {"final.pt": b"whole"})
    store.publish(key, source)
    assert (store.open_dir(key, verify=True) / "final.pt").read_bytes() == b"whole"


def test_failed_writer_leaves_nothing(store):
    key = "evaluation/e1"
    with pytest.raises(RuntimeError):
        with store.writer(key) as out:
            write_files(out, {"metrics.json": b"{}"})
            raise RuntimeError("stage crashed")
    assert not store.exists(key)
    assert not store.path(key).exists()
    assert list((store.root / "_tmp").iterdir()) == []


def test_retry_finds_the_completed_output_and_keeps_it(store):
    key = "evaluation/e2"
    with store.writer(key) as out:
        write_files(out, {"metrics.json": b'{"success": 1}'})
    first = store.completion(key)
    with store.writer(key) as out:  # a duplicate delivery of the same job
        write_files(out, {"metrics.json": b'{"success": 0}'})
    assert store.completion(key) == first
    assert (store.open_dir(key) / "metrics.json").read_bytes() == b'{"success": 1}'


def test_concurrent_publishers_of_one_key_agree(store):
    key = "dataset/race"
    sources = []
    for i in range(4):
        source = store.root / f"src{i}"
        write_files(source, {"data.bin": bytes([i]) * 100})
        sources.append(source)
    results = [None] * 4

    def publish(i):
        results[i] = store.publish(key, sources[i])

    threads = [threading.Thread(target=publish, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len({r.sha256 for r in results}) == 1  # every publisher got the winner's completion
    assert store.open_dir(key, verify=True)
    assert not any(s.exists() for s in sources)


def test_staging_survives_until_published(store):
    key = "checkpoint/c1"
    staging = store.staging(key)
    write_files(staging, {"ckpt-100.pt": b"a"})
    assert store.staging(key) == staging and (staging / "ckpt-100.pt").exists()  # a retry sees it
    store.publish(key, staging)
    assert not staging.exists()
    assert (store.open_dir(key) / "ckpt-100.pt").exists()


def test_tampered_artifact_is_detected(store):
    key = "dataset/tamper"
    with store.writer(key) as out:
        write_files(out, {"shard-0.npz": b"good data"})
    (store.path(key) / "shard-0.npz").write_bytes(b"bad data!")
    store.open_dir(key)  # cheap check: the marker is there
    with pytest.raises(ChecksumMismatch, match="shard-0.npz"):
        store.open_dir(key, verify=True)


def test_uris_and_paths_open_the_same_store(tmp_path):
    a = open_store(tmp_path / "root")
    b = open_store((tmp_path / "root").as_uri())
    c = open_store(str(tmp_path / "root"))
    assert a.uri == b.uri == c.uri
    with a.writer("dataset/x") as out:
        write_files(out, {"f": b"1"})
    assert b.exists("dataset/x") and c.exists("dataset/x")


@pytest.mark.parametrize("bad", ["noslash", "../etc/passwd", "dataset/../x", "_staging/x", "dataset/a b", ""])
def test_bad_keys_are_refused(store, bad):
    with pytest.raises(ValueError, match="artifact key"):
        store.exists(bad)


def test_unsupported_uri_scheme_is_refused():
    with pytest.raises(ValueError, match="unsupported scheme 's3'"):
        open_store("s3://bucket/root")


def test_a_mark_is_made_once_and_is_never_an_artifact(store):
    assert store.mark("tracked/job-1") is True
    assert store.mark("tracked/job-1") is False  # a retry finds it
    assert store.mark("tracked/job-2") is True
    assert not store.exists("tracked/job-1")
    store.unmark("tracked/job-1")
    store.unmark("tracked/job-1")  # already gone: nothing to do
    assert store.mark("tracked/job-1") is True
    with pytest.raises(ValueError):
        store.mark("../outside")
