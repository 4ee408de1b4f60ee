"""Settings from the environment (HJEPA_*) and .env; the SQLite engine's WAL and busy timeout."""

from __future__ import annotations

import sqlalchemy as sa

from service.db import SQLITE_BUSY_TIMEOUT_MS, Database
from service.settings import Settings


def test_defaults_live_in_the_data_dir(monkeypatch, tmp_path):
    for name in ("HJEPA_DATABASE_URL", "HJEPA_MLFLOW_TRACKING_URI", "HJEPA_ARTIFACT_ROOT", "HJEPA_RAY_ADDRESS"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HJEPA_DATA_DIR", str(tmp_path / "state"))
    settings = Settings(_env_file=None)
    assert settings.database_url == f"sqlite:///{tmp_path}/state/hjepa.db"
    assert settings.mlflow_tracking_uri == f"sqlite:///{tmp_path}/state/mlflow.db"
    assert settings.artifact_dir == tmp_path / "state" / "artifacts"
    assert settings.ray_address is None  # start a local Ray


def test_environment_and_dotenv_override(monkeypatch, tmp_path):
    monkeypatch.delenv("HJEPA_DATABASE_URL", raising=False)
    env_file = tmp_path / ".env"
    env_file.write_text("HJEPA_DATABASE_URL=postgresql+psycopg://db/team\nHJEPA_LEASE_SECONDS=5\n")
    monkeypatch.setenv("HJEPA_RAY_ADDRESS", "ray://head:10001")
    monkeypatch.setenv("HJEPA_ARTIFACT_ROOT", "s3://bucket/hjepa")
    settings = Settings(_env_file=env_file)
    assert (settings.database_url, settings.lease_seconds) == ("postgresql+psycopg://db/team", 5.0)
    assert settings.ray_address == "ray://head:10001"
    assert settings.artifact_dir is None  # remote: not served by the API


def test_sqlite_runs_in_wal_mode_with_a_busy_timeout(tmp_path):
    db = Database(f"sqlite:///{tmp_path / 'nested' / 'x.db'}")  # the folder is created
    try:
        with db.read() as session:
            assert session.execute(sa.text("PRAGMA journal_mode")).scalar() == "wal"
            assert session.execute(sa.text("PRAGMA busy_timeout")).scalar() == SQLITE_BUSY_TIMEOUT_MS
            assert session.execute(sa.text("PRAGMA foreign_keys")).scalar() == 1
    finally:
        db.dispose()
