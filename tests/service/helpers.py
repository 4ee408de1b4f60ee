"""Small builders for service tests: members, and sweep plans made of hand-written stage specs
(the queue does not care what a payload means, only about keys and dependencies)."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Iterator
from datetime import datetime, timedelta

import uvicorn

from hjepa_core.configs.stages import Resources, StageSpec
from service import auth
from service.db import Database
from service.tables import User, utcnow
from service.sweeps import PlannedRun, StoredSweep, SweepPlan, store_sweep


def make_user(db: Database, name: str, admin: bool = False) -> tuple[User, str]:
    with db.write() as session:
        user = auth.create_user(session, name, is_admin=admin)
        _, token = auth.issue_token(session, user)
    return user, token


def chain(dataset: str, model: str = "m", seed: int = 0, gpus: float = 0.0) -> list[StageSpec]:
    """collect(dataset) -> train(model, seed) -> evaluate(seed)."""
    collect = StageSpec.build("collect", {"dataset": dataset})
    train = StageSpec.build("train", {"model": model, "seed": seed}, [collect.key],
                            Resources(num_cpus=2, num_gpus=gpus, memory_mb=4096))
    evaluate = StageSpec.build("evaluate", {"episodes": 4, "seed": seed}, [train.key])
    return [collect, train, evaluate]


def plan(cells: list[list[StageSpec]], name: str = "sweep", priority: int = 0) -> SweepPlan:
    runs = [PlannedRun(params={"cell": i}, spec={"cell": i, "keys": [s.key for s in stages]},
                       spec_hash=f"h{i}", seed=0, stages=stages) for i, stages in enumerate(cells)]
    return SweepPlan(name=name, spec={"name": name, "cells": [r.spec for r in runs]}, priority=priority, runs=runs)


def submit(db: Database, owner: User, sweep: SweepPlan, max_attempts: int = 3) -> StoredSweep:
    with db.write() as session:
        return store_sweep(session, owner, sweep, max_attempts=max_attempts)


class Clock:
    """A clock the test moves by hand."""

    def __init__(self, start: datetime | None = None):
        self.now = start or utcnow()

    def __call__(self) -> datetime:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


def sweep_yaml(name: str = "s", grid: str = "{data.fraction: [0.5, 1.0]}", seeds: str = "[0, 1]",
               base: str = "{task: reach}") -> str:
    return f"name: {name}\nbase: {base}\ngrid: {grid}\nseeds: {seeds}\n"


YAML = {"content-type": "application/yaml"}


def row_counts(db: Database) -> dict[str, int]:
    import sqlalchemy as sa

    from service.tables import Base

    with db.read() as session:
        return {t.name: session.scalar(sa.select(sa.func.count()).select_from(t)) for t in Base.metadata.sorted_tables}


@contextlib.contextmanager
def served(app) -> Iterator[int]:
    """The app behind a real uvicorn on a free port (keep-alive is the server's, not TestClient's)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, lifespan="off", log_level="critical"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(10)
