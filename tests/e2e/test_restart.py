"""The API + scheduler process (`hjepa serve`, with its embedded Ray) killed by SIGKILL mid-sweep and
started again: the sweep completes, no run is lost, no MLflow run is duplicated.

Restarted under the same scheduler id, it re-adopts the jobs still leased to it (no attempt is
spent); under a new id (slow: waits for the leases), the jobs return to the queue when their
leases expire and run again as a second attempt."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from service.jobs.states import JOB_ACTIVE, JobStatus, RunStatus, Stage
from tests.e2e.conftest import make_service
from tests.e2e.specs import sweep_experiment, sweep_yaml
from tests.workers.conftest import free_port
from workers.tracking import RUN_KEY_TAG

START_TIMEOUT_S = 120  # importing torch, Ray and MLflow and starting Ray, with room for a loaded machine
SWEEP_TIMEOUT_S = 600  # four trainings, each closing with the energy probe, on a machine the suite loads
LEASE_S = 6.0


class Server:
    """`hjepa serve` in its own process group (its Ray processes included), so it can be killed whole."""

    def __init__(self, data_dir: Path, scheduler_id: str, log_path: Path):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = dict(os.environ, HJEPA_DATA_DIR=str(data_dir), HJEPA_LEASE_SECONDS=str(LEASE_S),
                   HJEPA_BACKOFF_BASE_SECONDS="0.2", HJEPA_SCHEDULER_WORKER_ID=scheduler_id,
                   HJEPA_SCHEDULER_POLL_SECONDS="0.2", MUJOCO_GL="egl", RAY_ADDRESS="")
        with open(log_path, "a") as log:
            self.proc = subprocess.Popen(
                [str(Path(sys.executable).with_name("hjepa")), "serve", "--port", str(self.port),
                 "--log-level", "warning"],
                stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        self.log_path = log_path

    def wait_ready(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            assert self.proc.poll() is None, f"hjepa serve exited: {self.log_path.read_text()[-3000:]}"
            try:
                if httpx.get(f"{self.url}/ready", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, f"hjepa serve not ready in {START_TIMEOUT_S} s"
            time.sleep(0.2)

    def kill(self, sig: int = signal.SIGKILL, timeout: float = 30.0) -> None:
        """Signal the whole process group (the server and the Ray it started) and wait until it is gone."""
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        deadline = time.monotonic() + timeout
        while group_alive(self.proc.pid):  # Ray's own processes leave a moment later
            if time.monotonic() > deadline:
                os.killpg(self.proc.pid, signal.SIGKILL)
            time.sleep(0.1)


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


@pytest.mark.parametrize("same_id", [True, pytest.param(False, marks=pytest.mark.slow)],
                         ids=["re-adopted", "re-queued"])
def test_a_killed_server_restarts_and_the_sweep_completes_without_loss_or_duplicates(tmp_path, same_id):
    service = make_service(tmp_path / "data")
    log_path = tmp_path / "serve.log"
    server = Server(tmp_path / "data", "e2e-restart", log_path)
    try:
        server.wait_ready()
        text = sweep_yaml("restart", {"data.fraction": [0.5, 1.0]}, seeds=[0, 1], train={"steps": 30})
        response = httpx.post(f"{server.url}/sweeps", content=text, timeout=60,
                              headers={**service.headers, "content-type": "application/yaml"})
        assert response.status_code == 202, response.text
        sweep_id = response.json()["sweep_id"]

        deadline = time.monotonic() + SWEEP_TIMEOUT_S
        while True:  # mid-sweep: some work done, some in flight
            jobs = service.jobs(sweep_id)
            if any(j.status == JobStatus.succeeded for j in jobs) and any(j.status in JOB_ACTIVE for j in jobs):
                break
            assert time.monotonic() < deadline, f"the sweep never got going: {log_path.read_text()[-3000:]}"
            time.sleep(0.05)
        server.kill()
        orphans = [j for j in service.jobs(sweep_id) if j.status in JOB_ACTIVE]
        assert orphans and all(j.worker_id == "e2e-restart" for j in orphans)
        assert any(j.status != JobStatus.succeeded for j in service.jobs(sweep_id))

        server = Server(tmp_path / "data", "e2e-restart" if same_id else "e2e-restart-2", log_path)
        server.wait_ready()
        while any(run.status in (RunStatus.queued, RunStatus.running) for run in service.runs(sweep_id)):
            assert time.monotonic() < deadline + SWEEP_TIMEOUT_S, f"sweep stalled: {log_path.read_text()[-3000:]}"
            time.sleep(0.2)
    finally:
        server.kill(signal.SIGTERM)

    runs = service.runs(sweep_id)
    assert len(runs) == 4 and all(run.status == RunStatus.succeeded for run in runs)  # no run lost
    jobs = service.jobs(sweep_id)
    assert all(j.status == JobStatus.succeeded for j in jobs)
    retried = {j.id for j in jobs if j.attempts > 1}
    if same_id:
        assert not retried  # re-adopted: the crash cost no attempt
    else:
        assert retried == {j.id for j in orphans}  # re-queued after their leases expired
    assert [j.stage for j in jobs].count(Stage.collect) == 1
    for run in runs:
        assert {"dataset_trajectories", "loss", "success_rate"} <= set(service.metrics(run.id))

    client = service.mlflow()
    experiment = sweep_experiment(client, sweep_id)
    tracked = client.search_runs([experiment.experiment_id])
    keys = [r.data.tags[RUN_KEY_TAG] for r in tracked]
    assert sorted(keys) == sorted(str(run.id) for run in runs)  # one MLflow run per run row, none twice
    by_key = {r.data.tags[RUN_KEY_TAG]: r.info.run_id for r in tracked}
    assert all(by_key[str(run.id)] == run.mlflow_run_id for run in runs)
