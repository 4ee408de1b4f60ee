"""`hjepa artifacts`: list a run's artifacts, the files of one, and download them, never outside --out."""

from __future__ import annotations

import pytest

from service.cli import artifacts as artifacts_cli
from service.client import Client
from tests.service.test_artifact_files import stored  # noqa: F401 (a fixture: two artifacts on disk)
from tests.service.test_cli import cli

SQLITE_ONLY = pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # files, not SQL, are under test


@pytest.fixture
def as_alice(client, members) -> Client:
    return Client("http://test", members["alice"].token, http=client)


@SQLITE_ONLY
def test_list_files_and_download_a_directory_artifact(as_alice, stored, tmp_path, capsys):  # noqa: F811
    _, directory, plain = stored
    run_id = as_alice.request("GET", "/runs")["items"][0]["id"]
    assert cli(["artifacts", str(run_id)], as_alice) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[1].split()[:3] == [str(directory), "1", "dataset"] and "2 of 2 artifacts" in out

    assert cli(["artifacts", "--files", str(directory)], as_alice) == 0
    assert capsys.readouterr().out.split() == ["bytes", "path", "8", "manifest.json", "10", "shards/0.npz",
                                               "2", "of", "2", "files"]

    out_dir = tmp_path / "got"
    assert cli(["artifacts", "--download", str(directory), "--out", str(out_dir)], as_alice) == 0
    assert (out_dir / "manifest.json").read_bytes() == b'{"n": 2}'
    assert (out_dir / "shards" / "0.npz").read_bytes() == b"shard-zero"
    assert cli(["artifacts", "--download", str(plain), "--file", "plain.json", "--out", str(out_dir)], as_alice) == 0
    assert (out_dir / "plain.json").read_bytes() == b"{}"

    assert cli(["artifacts", "--download", str(directory), "--file", "missing.json"], as_alice) == 1
    assert "HTTP 404" in capsys.readouterr().err
    assert cli(["artifacts"], as_alice) == 2


def test_a_server_named_path_never_lands_outside_the_out_dir(tmp_path):
    assert artifacts_cli.inside(tmp_path, "a/b.txt") == (tmp_path / "a" / "b.txt").resolve()
    for name in ("../escape.txt", "a/../../escape.txt", "/etc/passwd"):
        with pytest.raises(ValueError, match="outside"):
            artifacts_cli.inside(tmp_path, name)
