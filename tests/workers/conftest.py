"""Fixtures of the workers tests: a real `mlflow server` process and a TCP relay that can cut it off."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

MLFLOW_START_TIMEOUT_S = 90  # generous: on a loaded machine the start can take many times its usual seconds


# Ports a server started later can still have: below the kernel's ephemeral range (32768-60999), which
# outgoing connections and every `bind(0)` draw from, and above Ray's worker ports (10002-19999). A port
# from `bind(0)` can be taken again by the Ray a server starts before it binds its own.
SERVER_PORTS = range(20000, 32768)


def free_port() -> int:
    """A port nothing listens on now, from `SERVER_PORTS`."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        port = rng.choice(SERVER_PORTS)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free port in {SERVER_PORTS}")


@dataclass
class MlflowServer:
    uri: str
    log_path: Path

    def requests_to(self, endpoint: str) -> int:
        """How many requests the server has logged for an endpoint (uvicorn's access log)."""
        return sum(endpoint in line for line in self.log_path.read_text().splitlines())


@contextlib.contextmanager
def running_mlflow(argv: list[str], port: int, log_path: Path, env: dict[str, str] | None = None) -> Iterator[str]:
    """Run an `mlflow` command (`server` or `ui`, listening on 127.0.0.1:`port`) until the block ends;
    yields its address once /health answers. The process group it starts is ended after. `env`
    adds to the environment it gets (the basic-auth app's settings, say)."""
    env = dict(os.environ, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false", **(env or {}))
    with open(log_path, "w") as log:
        proc = subprocess.Popen([str(Path(sys.executable).with_name("mlflow")), *argv], stdout=log,
                                stderr=subprocess.STDOUT, env=env, start_new_session=True)
    uri = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + MLFLOW_START_TIMEOUT_S
        while True:
            if proc.poll() is not None:
                pytest.fail(f"mlflow {argv[0]} exited: {log_path.read_text()[-2000:]}")
            try:
                if httpx.get(f"{uri}/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"mlflow {argv[0]} did not start in {MLFLOW_START_TIMEOUT_S} s")
            time.sleep(0.25)
        yield uri
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # the group this helper started, nothing else
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture(scope="session")
def mlflow_server(tmp_path_factory):
    """`mlflow server` with a SQLite backend and the artifact proxy, as the team deployment runs it."""
    root = tmp_path_factory.mktemp("mlflow-server")
    port = free_port()
    log_path = root / "server.log"
    argv = ["server", "--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}",
            "--serve-artifacts", "--artifacts-destination", str(root / "artifacts"),
            "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    with running_mlflow(argv, port, log_path) as uri:
        yield MlflowServer(uri=uri, log_path=log_path)


class TcpRelay:
    """Forwards a local port to a target; `down()` refuses connections and cuts open ones, `up()`
    restores service on the same port. Simulates an MLflow server outage with the real server."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.port = free_port()
        self._listener: socket.socket | None = None
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def up(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(16)
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def down(self) -> None:
        if self._listener is not None:
            try:
                self._listener.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept(); close() alone would not
            except OSError:
                pass
            self._listener.close()
            self._listener = None
        with self._lock:
            for s in self._open:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()
            self._open.clear()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target_port))
            with self._lock:
                self._open |= {client, upstream}
            threading.Thread(target=self._pipe, args=(client, upstream), daemon=True).start()
            threading.Thread(target=self._pipe, args=(upstream, client), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass


@pytest.fixture
def relay(mlflow_server):
    relay = TcpRelay(int(mlflow_server.uri.rsplit(":", 1)[1]))
    yield relay
    relay.down()
