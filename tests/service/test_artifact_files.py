"""Directory artifacts: list their files, download one by name, never anything outside."""

from __future__ import annotations

import pytest

from service.jobs.queue import ArtifactRecord, JobQueue
from tests.service.helpers import YAML, sweep_yaml

pytestmark = pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # files, not SQL, are under test


@pytest.fixture
def stored(client, members, app, settings, tmp_path):
    """A directory artifact (dataset/ with a nested file and a symlink out), a file artifact, and a secret
    outside the artifact root."""
    alice = members["alice"]
    assert client.post("/sweeps", content=sweep_yaml(grid="{}", seeds="[0]"),
                       headers={**alice.headers, **YAML}).status_code == 202
    root = settings.artifact_dir
    dataset = root / "dataset" / "abc"
    (dataset / "shards").mkdir(parents=True)
    (dataset / "manifest.json").write_bytes(b'{"n": 2}')
    (dataset / "shards" / "0.npz").write_bytes(b"shard-zero")
    secret = tmp_path / "secret.txt"
    secret.write_bytes(b"do not serve")
    (dataset / "leak").symlink_to(secret)
    (root / "sibling").mkdir()
    (root / "sibling" / "other.bin").write_bytes(b"another artifact")
    (root / "plain.json").write_bytes(b"{}")
    queue = JobQueue(app.state.db, settings)
    [collect] = queue.claim("w")
    queue.complete(collect.id, {}, [ArtifactRecord("dataset", "dataset", dataset.as_uri(), "sha256:aa", 18),
                                   ArtifactRecord("plain", "dataset", (root / "plain.json").as_uri(), "sha256:bb", 2)])
    directory, plain = client.get("/artifacts", headers=alice.headers).json()["items"]
    return alice.headers, directory["id"], plain["id"]


def test_a_directory_artifact_lists_its_files(client, stored):
    headers, directory, plain = stored
    listing = client.get(f"/artifacts/{directory}/files", headers=headers).json()
    assert listing["items"] == [{"path": "manifest.json", "size_bytes": 8}, {"path": "shards/0.npz", "size_bytes": 10}]
    assert listing["total"] == 2  # the symlink out of the artifact is not listed
    assert client.get(f"/artifacts/{plain}/files", headers=headers).json()["items"] == [
        {"path": "plain.json", "size_bytes": 2}]


def test_a_file_of_a_directory_artifact_downloads_by_name(client, stored):
    headers, directory, plain = stored
    for name, content in (("manifest.json", b'{"n": 2}'), ("shards/0.npz", b"shard-zero")):
        response = client.get(f"/artifacts/{directory}/download", params={"file": name}, headers=headers)
        assert response.status_code == 200 and response.content == content
    assert client.get(f"/artifacts/{plain}/download", headers=headers).content == b"{}"


def test_a_directory_without_a_file_name_is_422_naming_the_parameter(client, stored):
    headers, directory, _ = stored
    response = client.get(f"/artifacts/{directory}/download", headers=headers)
    assert response.status_code == 422 and response.json()["detail"][0]["loc"] == ["query", "file"]


@pytest.mark.parametrize("name", [
    "../../sibling/other.bin", "../abc/../../plain.json", "shards/../../../plain.json", "leak",
    "/etc/passwd", "%2e%2e/manifest.json", "shards", "missing.json", "..", ".", "shards/0.npz/..",
])
def test_nothing_outside_the_artifact_is_served(client, stored, name):
    headers, directory, plain = stored
    response = client.get(f"/artifacts/{directory}/download", params={"file": name}, headers=headers)
    assert response.status_code == 404, (name, response.text)
    assert client.get(f"/artifacts/{plain}/download", params={"file": name}, headers=headers).status_code == 404
