"""Store URIs handed to Ray workers do not depend on the scheduler's working directory."""

from workers.uris import absolute_uri


def test_relative_paths_become_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert absolute_uri("sqlite:///data/mlflow.db") == f"sqlite:///{(tmp_path / 'data' / 'mlflow.db').as_posix()}"
    assert absolute_uri("data/artifacts") == (tmp_path / "data" / "artifacts").as_uri()


def test_absolute_and_remote_uris_are_kept():
    assert absolute_uri("sqlite:////srv/mlflow.db") == "sqlite:////srv/mlflow.db"
    assert absolute_uri("http://mlflow:5000") == "http://mlflow:5000"
    assert absolute_uri("s3://bucket/artifacts") == "s3://bucket/artifacts"
