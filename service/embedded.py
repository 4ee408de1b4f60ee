"""The service embedded in one process, as `hjepa demo` and the service benchmark run it: the real
API served by uvicorn on a free local port of 127.0.0.1 in a thread, and a token of the member that
process acts as."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: the service benchmark reads API_THREAD before it starts anything
    from service.db import Database

SERVER_START_TIMEOUT_S = 60.0
API_THREAD = "hjepa-demo-api"  # the server thread's name (the service benchmark counts its CPU by it)


def member_token(db: Database, name: str, label: str) -> str:
    """A fresh token of the member `name` (created on first use)."""
    from service import auth

    with db.write() as session:
        user = auth.find_user(session, name) or auth.create_user(session, name)
        _, token = auth.issue_token(session, user, label=label)
    return token


def serve_in_thread(app) -> tuple[str, Callable[[], None]]:
    """Serve `app` with uvicorn on a free local port in a thread; returns its URL and a stopper."""
    import uvicorn

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name=API_THREAD, daemon=True)
    thread.start()
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the demo's API server did not start")
        time.sleep(0.05)

    def stop() -> None:
        server.should_exit = True  # the lifespan's shutdown stops the scheduler
        thread.join(timeout=60)

    return f"http://127.0.0.1:{port}", stop
