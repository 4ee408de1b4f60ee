"""MLflow behind its basic-auth app, as the team deployment runs it: a real
`mlflow server --app-name basic-auth` with the configuration scripts/topology.sh writes. An anonymous
client gets 401 for every read and write an app without auth leaves open; the service's account, handed over by
the settings, tracks a run end to end; a member's account reads but cannot change the sweeps, nor
create an experiment (`service.mlflow_gate`, the configuration's authorization function)."""

from __future__ import annotations

import secrets
import subprocess
from pathlib import Path

import httpx
import pytest
from mlflow import MlflowClient
from pydantic import SecretStr

from service.settings import Settings, export_mlflow_credentials
from tests.workers.conftest import free_port, running_mlflow
from workers.metric_logger import MlflowMetricLogger
from workers.tracking import CONFIG_ARTIFACT, create_sweep_experiment, finish_run, start_tracked_run

ROOT = Path(__file__).resolve().parents[2]
SERVICE_USER = "hjepa"  # scripts/topology.sh's MLFLOW_USER
API = "/api/2.0/mlflow"


class AuthServer:
    def __init__(self, uri: str, password: str):
        self.uri, self.password = uri, password


@pytest.fixture(scope="module")
def auth_server(tmp_path_factory):
    root = tmp_path_factory.mktemp("mlflow-auth")
    ini = root / "mlflow-auth.ini"
    ini.write_text(subprocess.run(["bash", str(ROOT / "scripts" / "topology.sh"), "auth-ini", "native"],
                                  capture_output=True, text=True, check=True,
                                  env={"PATH": "/usr/bin:/bin", "TOPOLOGY_DIR": str(root)}).stdout)
    assert f"sqlite:///{root}/" in ini.read_text()  # its accounts live in this test's folder
    password = secrets.token_hex(24)
    port = free_port()
    argv = ["server", "--app-name", "basic-auth", "--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}",
            "--serve-artifacts", "--artifacts-destination", str(root / "artifacts"),
            "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    env = {"MLFLOW_AUTH_CONFIG_PATH": str(ini), "MLFLOW_AUTH_ADMIN_USERNAME": SERVICE_USER,
           "MLFLOW_AUTH_ADMIN_PASSWORD": password, "MLFLOW_FLASK_SERVER_SECRET_KEY": secrets.token_hex(16)}
    with running_mlflow(argv, port, root / "server.log", env=env) as uri:
        yield AuthServer(uri, password)


@pytest.fixture
def as_the_service(auth_server, monkeypatch, tmp_path) -> Settings:
    """The service's settings with the MLflow account, exported as the API and scheduler do at start;
    the environment is put back after the test."""
    for name in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD"):
        monkeypatch.setenv(name, "")  # recorded, so the teardown restores what was there before
    settings = Settings(data_dir=tmp_path, mlflow_tracking_uri=auth_server.uri, mlflow_tracking_username=SERVICE_USER,
                        mlflow_tracking_password=SecretStr(auth_server.password), _env_file=None)
    export_mlflow_credentials(settings)
    return settings


SWEEP_7: dict[str, str] = {}  # server -> the experiment made for sweep 7


@pytest.fixture
def tracked_run(as_the_service, auth_server) -> str:
    """A sweep's run as the scheduler and a stage log it: experiment, params, config.json, metrics."""
    uri = auth_server.uri
    if uri not in SWEEP_7:  # made once per server, as the service makes a sweep's experiment once
        SWEEP_7[uri] = create_sweep_experiment(MlflowClient(uri), 7)[0]
    run_id = start_tracked_run(uri, SWEEP_7[uri], 7, "70", {"task": "reach", "seed": 0},
                               tags={"owner": "alice", "spec_hash": "h70", "seed": 0}, run_name="micro s0")
    with MlflowMetricLogger(uri, run_id, flush_interval_s=0.1) as logger:
        logger.log_metrics({"eval/success_rate": 0.25}, 1)
    finish_run(uri, run_id, succeeded=True)
    return run_id


def _calls(run_id: str, experiment_id: str) -> list[tuple[str, str, dict | None]]:
    """Each unauthenticated call that MLflow without its auth app answers 200."""
    return [
        ("POST", f"{API}/experiments/search", {"max_results": 10}),
        ("POST", f"{API}/runs/search", {"experiment_ids": [experiment_id]}),
        ("GET", f"{API}/runs/get?run_id={run_id}", None),
        ("GET", f"/get-artifact?path={CONFIG_ARTIFACT}&run_uuid={run_id}", None),
        ("POST", f"{API}/runs/log-metric", {"run_id": run_id, "key": "eval/success_rate", "value": 1.0,
                                            "timestamp": 0, "step": 2}),
        ("POST", f"{API}/runs/set-tag", {"run_id": run_id, "key": "owner", "value": "mallory"}),
        ("POST", f"{API}/experiments/update", {"experiment_id": experiment_id, "new_name": "renamed"}),
        ("POST", f"{API}/experiments/create", {"name": "mallory's"}),
        ("PUT", f"/api/2.0/mlflow-artifacts/artifacts/{experiment_id}/{run_id}/artifacts/forged.txt", None),
        ("POST", f"{API}/runs/delete", {"run_id": run_id}),
        ("POST", f"{API}/experiments/delete", {"experiment_id": experiment_id}),
    ]


def _send(uri: str, method: str, path: str, body: dict | None, auth=None) -> int:
    content = b"forged" if method == "PUT" else None
    return httpx.request(method, uri + path, json=body, content=content, auth=auth, timeout=30).status_code


def test_the_service_account_tracks_a_run_end_to_end(tracked_run, auth_server, as_the_service):
    client = MlflowClient(auth_server.uri)
    run = client.get_run(tracked_run)
    assert run.info.status == "FINISHED" and run.data.tags["owner"] == "alice"
    assert run.data.metrics["eval/success_rate"] == 0.25
    assert CONFIG_ARTIFACT in {f.path for f in client.list_artifacts(tracked_run)}
    assert auth_server.password not in repr(as_the_service) + str(as_the_service.model_dump())


def test_anonymous_and_wrong_password_requests_are_refused(tracked_run, auth_server):
    client = MlflowClient(auth_server.uri)
    experiment_id = client.get_run(tracked_run).info.experiment_id
    calls = _calls(tracked_run, experiment_id)
    refused = {path.split("?")[0]: _send(auth_server.uri, method, path, body) for method, path, body in calls}
    assert set(refused.values()) == {401}, refused
    for auth in ((SERVICE_USER, "not-the-password"), ("mallory", auth_server.password)):  # a read and a write
        assert [_send(auth_server.uri, *calls[i], auth) for i in (2, 4)] == [401, 401], auth
    run = client.get_run(tracked_run)  # nothing was forged, renamed or deleted
    assert run.info.lifecycle_stage == "active" and run.data.tags["owner"] == "alice"
    assert run.data.metrics["eval/success_rate"] == 0.25
    assert client.get_experiment(experiment_id).name == "hjepa/sweep-7"
    assert "forged.txt" not in {f.path for f in client.list_artifacts(tracked_run)}
    assert httpx.get(auth_server.uri + "/health").status_code == 200  # health checks need no account


def test_a_member_account_reads_but_cannot_change_the_sweeps(tracked_run, auth_server):
    from mlflow.server import get_app_client

    password = secrets.token_hex(12)
    get_app_client("basic-auth", tracking_uri=auth_server.uri).create_user("alice", password)  # as the admin
    experiment_id = MlflowClient(auth_server.uri).get_run(tracked_run).info.experiment_id
    answers = {path.split("?")[0]: _send(auth_server.uri, method, path, body, ("alice", password))
               for method, path, body in _calls(tracked_run, experiment_id)}
    reads = [f"{API}/experiments/search", f"{API}/runs/search", f"{API}/runs/get", "/get-artifact"]
    assert {answers.pop(path) for path in reads} == {200}
    assert set(answers.values()) == {403}, answers  # every change to the service's sweep, and creating one
    assert _send(auth_server.uri, "POST", f"{API}/users/create",
                 {"username": "mallory", "password": secrets.token_hex(12)}, ("alice", password)) == 403
