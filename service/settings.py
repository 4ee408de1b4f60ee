"""Service settings: environment variables prefixed `HJEPA_` (or a `.env` file), embedded defaults.

Everything lives under one data dir unless pointed elsewhere: the SQLite database, the local MLflow
store and the artifact folder. The data dir is `HJEPA_DATA_DIR`, else the nearest `.hjepa` folder
in the working directory or above it (as git finds `.git`), else `./.hjepa`; the server and every
command find it the same way, so a token made in one place is valid where the server runs from the
same tree (`data_dir_source` says how it was found). A team deployment sets
`HJEPA_DATABASE_URL=postgresql+psycopg://...`, `HJEPA_RAY_ADDRESS` and `HJEPA_MLFLOW_TRACKING_URI`,
and, for an MLflow server behind its basic-auth app, the account the service logs with.
"""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATA_DIR = Path(".hjepa")
DATA_DIR_ENV = "HJEPA_DATA_DIR"


def nearest_data_dir(start: Path | None = None) -> Path:
    """The nearest `.hjepa` folder at or above `start` (the working directory), else `./.hjepa`."""
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / DEFAULT_DATA_DIR).is_dir():
            return folder / DEFAULT_DATA_DIR
    return DEFAULT_DATA_DIR


def data_dir_source(settings: Settings) -> str:
    """How the settings' data dir was found, for messages that name the database in use."""
    if os.environ.get(DATA_DIR_ENV):
        return f"{DATA_DIR_ENV}={os.environ[DATA_DIR_ENV]}"
    if settings.data_dir.resolve() == (Path.cwd() / DEFAULT_DATA_DIR).resolve():
        return f"./{DEFAULT_DATA_DIR} in the working directory"
    return f"the nearest {DEFAULT_DATA_DIR} above the working directory"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="HJEPA_", env_file=".env", extra="ignore")

    data_dir: Path = Field(default_factory=nearest_data_dir,
                           description="local state: SQLite DB, MLflow store, artifacts (default: the nearest "
                                       ".hjepa folder at or above the working directory, else ./.hjepa)")
    database_url: str = Field("", description="SQLAlchemy URL; default: SQLite file in the data dir")
    ray_address: str | None = Field(None, description="Ray cluster address; None starts a local Ray")
    mlflow_tracking_uri: str = Field("", description="default: a SQLite MLflow store in the data dir")
    mlflow_artifact_root: str = Field("", description="where MLflow keeps run artifacts; default: data_dir/mlartifacts")
    artifact_root: str = Field("", description="where stage outputs are written; default: data_dir/artifacts")
    # MLflow's client reads these from MLFLOW_TRACKING_USERNAME / _PASSWORD, which also work as they are
    # (and are what the Ray nodes need); these let `.env` hold them, see export_mlflow_credentials.
    mlflow_tracking_username: str | None = Field(None, description="the MLflow server's account for the service "
                                                                   "(unset: MLflow's MLFLOW_TRACKING_USERNAME applies)")
    mlflow_tracking_password: SecretStr | None = Field(None, description="its password, never printed (unset: "
                                                                         "MLFLOW_TRACKING_PASSWORD applies)")

    # Admission control
    max_sweep_runs: int = Field(2_000, ge=1, description="largest grid x seeds one sweep may expand to")
    owner_quota_runs: int = Field(20_000, ge=1, description="most unfinished runs one member may hold")
    max_body_bytes: int = Field(1_000_000, ge=1_024, description="largest request body accepted")
    owner_sweeps_per_hour: int = Field(600, ge=1, description="most sweeps one member may submit in any hour")
    owner_runs_per_hour: int = Field(20_000, ge=1, description="most runs one member's sweeps may create in any hour")
    owner_reads_per_minute: int = Field(1_200, ge=1, description="most authenticated GETs one member may make per "
                                                                 "minute, bursts of a minute's worth included (each "
                                                                 "API process counts its own)")

    # Queue
    lease_seconds: float = Field(60.0, gt=0, description="a claimed job is lost unless heartbeated within this")
    max_attempts: int = Field(3, ge=1, le=100, description="attempts before a job is failed for good")
    backoff_base_seconds: float = Field(5.0, ge=0, description="retry delay after attempt a: base * 2**(a-1)")
    backoff_max_seconds: float = Field(600.0, ge=0, description="cap on the retry delay")

    # Fits as jobs: a fit larger than this is queued and run by a fit worker, not inside its request.
    # Its lease and attempts are the queue's (lease_seconds, max_attempts).
    fit_sync_max_work: int = Field(500_000, ge=0,
                                   description="largest fit answered inside its request (201), in refits x runs: "
                                               "(1 + bootstrap resamples + the runs under leave-one-out) x runs "
                                               "fitted; a larger one is queued (202 and a status to poll)")
    fit_workers: int = Field(1, ge=0, le=64, description="threads of `hjepa serve` that run queued fits (0: none "
                                                         "in this process; another replica's run them)")
    fit_poll_seconds: float = Field(1.0, gt=0, description="how often an idle fit worker looks for queued fits")

    # Client side (the CLI)
    api_url: str = Field("http://127.0.0.1:8000", description="where `hjepa` CLI commands send requests")
    token: SecretStr | None = Field(None, description="the member's bearer token for the CLI")

    @model_validator(mode="after")
    def _fill_data_dir_defaults(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{(self.data_dir / 'hjepa.db').as_posix()}"
        if not self.mlflow_tracking_uri:
            self.mlflow_tracking_uri = f"sqlite:///{(self.data_dir / 'mlflow.db').as_posix()}"
        if not self.mlflow_artifact_root:
            self.mlflow_artifact_root = (self.data_dir / "mlartifacts").as_posix()
        if not self.artifact_root:
            self.artifact_root = (self.data_dir / "artifacts").as_posix()
        return self

    @property
    def artifact_dir(self) -> Path | None:
        """The artifact root as a local folder, or None when it is a remote URI (s3://...)."""
        root = self.artifact_root
        if root.startswith("file://"):
            return Path(root.removeprefix("file://"))
        return None if "://" in root else Path(root)


MLFLOW_CREDENTIAL_ENV = {"mlflow_tracking_username": "MLFLOW_TRACKING_USERNAME",
                         "mlflow_tracking_password": "MLFLOW_TRACKING_PASSWORD"}


def export_mlflow_credentials(settings: Settings) -> None:
    """Hand the settings' MLflow account to MLflow's client, which reads MLFLOW_TRACKING_USERNAME and
    _PASSWORD from the environment at each request (and sends them as HTTP basic auth). Set before a
    local Ray starts, they reach its workers too; a Ray cluster's nodes need them in their own
    environment (compose.yaml, scripts/topology.sh). Unset settings leave the environment alone."""
    for field, name in MLFLOW_CREDENTIAL_ENV.items():
        value = getattr(settings, field)
        if isinstance(value, SecretStr):
            value = value.get_secret_value()
        if value:
            os.environ[name] = value


class SchedulerConfig(BaseSettings):
    """Scheduler settings: environment variables prefixed `HJEPA_SCHEDULER_` (or `.env`)."""

    model_config = SettingsConfigDict(env_prefix="HJEPA_SCHEDULER_", env_file=".env", extra="ignore")

    enabled: bool = Field(True, description="`hjepa serve` runs a scheduler beside the API (false: API only)")
    worker_id: str = Field("", max_length=128,
                           description="the lease holder's name; give a restarted scheduler the same one to "
                                       "re-adopt its jobs at once. Default: unique per process")
    poll_seconds: float = Field(0.5, gt=0, description="how often an idle scheduler looks for new jobs")
    max_claim: int = Field(16, ge=1, description="most jobs claimed in one turn")
    claim_ahead: float = Field(1.0, ge=0, le=10,
                               description="claim up to this much of the cluster's capacity beyond it, so Ray has "
                                           "the next tasks queued when running ones finish (0: exactly the capacity)")
    mlflow_retry_seconds: float = Field(30.0, ge=0, description="after an MLflow failure, leave it alone this long")
    tracking_threads: int = Field(4, ge=1, description="threads that create and end MLflow runs on an MLflow server "
                                                       "(a local SQLite store always gets one)")
    requeue_every_seconds: float = Field(1.0, gt=0, description="how often expired leases are returned to the queue")
