"""API and queue throughput on PostgreSQL: sweep creation, filtered run pages, concurrent claims.

claims_per_s claims one job per call; claims_per_s_batchN claims N per call, as a scheduler
with N free slots does. Uses a throwaway database (CREATE DATABASE hjepa_bench_<random> on the PostgreSQL at --pg,
dropped afterwards). The API's performance targets: post_sweep_1000_runs_s <= 1, get_runs_p99_ms <= 50
with 10,000 runs stored, claims_per_s >= 200 with 4 concurrent claimers.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import threading
import time
import uuid

PG_ADMIN_DSN = "host={host} port={port} user={user} dbname={dbname}"
PRESETS = ["nano", "micro", "mini", "tiny", "small"]
FRACTIONS = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]


def add_postgres_arguments(parser: argparse.ArgumentParser) -> None:
    """The PostgreSQL server that holds the benchmarks' throwaway databases."""
    parser.add_argument("--pg-host", default="127.0.0.1")
    parser.add_argument("--pg-port", type=int, default=5432)
    parser.add_argument("--pg-user", default="postgres")
    parser.add_argument("--pg-admin-db", default="test", help="database to connect to for CREATE/DROP DATABASE")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_postgres_arguments(parser)
    parser.add_argument("--stored", type=int, default=10_000, help="runs stored before timing GET /runs")
    parser.add_argument("--requests", type=int, default=300, help="GET /runs requests timed")
    parser.add_argument("--claims", type=int, default=2_000, help="jobs claimed by the concurrent claimers")
    parser.add_argument("--claimers", type=int, default=4)
    parser.add_argument("--batch", type=int, default=8, help="jobs per claim call in the batched measurement")


def sweep_body(name: str, trajectories: int, seeds: int = 20) -> str:
    """A 5 presets x 10 fractions x `seeds` sweep (1,000 runs at 20 seeds); `trajectories` makes its data new."""
    return json.dumps({"name": name, "base": {"task": "reach", "data": {"trajectories": trajectories}},
                       "grid": {"model.preset": PRESETS, "data.fraction": FRACTIONS}, "seeds": list(range(seeds))})


@contextlib.contextmanager
def throwaway_database(args: argparse.Namespace):
    """A new PostgreSQL database on the server --pg-* names (its URL), dropped when the block ends."""
    import psycopg

    admin_dsn = PG_ADMIN_DSN.format(host=args.pg_host, port=args.pg_port, user=args.pg_user, dbname=args.pg_admin_db)
    name = f"hjepa_bench_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(admin_dsn, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://{args.pg_user}@{args.pg_host}:{args.pg_port}/{name}"
    finally:
        with psycopg.connect(admin_dsn, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def concurrent_claims(queue, claimers: int, total: int, batch: int) -> tuple[list[int], float]:
    """`claimers` threads claim `batch` jobs per call until `total` are claimed; (ids, seconds)."""
    claimed: list[int] = []
    lock = threading.Lock()
    barrier = threading.Barrier(claimers + 1)

    def claimer(worker: int) -> None:
        barrier.wait()
        while True:
            with lock:
                if len(claimed) >= total:
                    return
            jobs = queue.claim(f"bench-{worker}", n=batch)
            if not jobs:
                return
            with lock:
                claimed.extend(j.id for j in jobs)

    threads = [threading.Thread(target=claimer, args=(w,)) for w in range(claimers)]
    for t in threads:
        t.start()
    barrier.wait()
    start = time.perf_counter()
    for t in threads:
        t.join()
    return claimed, time.perf_counter() - start


def run(args: argparse.Namespace) -> dict:
    with throwaway_database(args) as url:
        return _measure(args, url)


def _measure(args: argparse.Namespace, url: str) -> dict:
    import sqlalchemy as sa
    from fastapi.testclient import TestClient

    from service import auth
    from service.api.main import create_app
    from service.db import Database, upgrade
    from service.jobs.queue import JobQueue
    from service.jobs.run_records import RunRecords
    from service.settings import Settings

    db = None
    try:
        upgrade(url)
        settings = Settings(database_url=url, max_sweep_runs=10_000, owner_quota_runs=10**9,
                            max_body_bytes=10_000_000, _env_file=None)
        db = Database(url)
        with db.write() as session:
            user = auth.create_user(session, "bench", is_admin=True)
            _, token = auth.issue_token(session, user)
        headers = {"Authorization": f"Bearer {token}", "content-type": "application/json"}
        result: dict = {}
        with TestClient(create_app(settings, db=db)) as client:
            client.post("/sweeps", content=sweep_body("warm-up", 1, seeds=1), headers=headers).raise_for_status()

            # 1. sweep creation: each sweep has new data, so every job is new (the slow path)
            timings, sweep_ids = [], []
            for i in range(max(1, args.stored // 1000)):
                start = time.perf_counter()
                response = client.post("/sweeps", content=sweep_body(f"bench-{i}", 100 + i), headers=headers)
                elapsed = time.perf_counter() - start
                response.raise_for_status()
                assert response.json()["runs"] == 1000
                timings.append(elapsed)
                sweep_ids.append(response.json()["sweep_id"])
            result["post_sweep_1000_runs_s"] = round(statistics.median(timings), 4)
            result["post_sweep_1000_runs_s_max"] = round(max(timings), 4)

            # 2. a filtered page with every run stored (metrics on half of them)
            queue = JobQueue(db, settings)
            runs = client.get("/runs", headers=headers, params={"limit": 1000, "offset": 1000}).json()
            RunRecords(db).record_metrics([r["id"] for r in runs["items"][::2]], {"success_rate": 0.7})
            with db.engine.begin() as connection:  # fresh tables: give the planner the statistics
                connection.execute(sa.text("ANALYZE"))  # autovacuum would soon have gathered
            stored = client.get("/runs", headers=headers, params={"limit": 1}).json()["total"]
            params = [
                {"sweep_id": sweep_ids[len(sweep_ids) // 2], "status": "queued", "spec": "model.preset=micro"},
                {"status": "queued", "spec": ["model.preset=mini", "data.fraction=0.5"], "limit": 50},
                {"metric": "success_rate>=0.5", "limit": 50},
                {"sweep_id": sweep_ids[-1], "offset": 500, "limit": 100},
            ]
            latencies = []
            for i in range(args.requests):
                start = time.perf_counter()
                response = client.get("/runs", headers=headers, params=params[i % len(params)])
                latencies.append((time.perf_counter() - start) * 1000)
                response.raise_for_status()
            result["runs_stored"] = stored
            result["get_runs_p50_ms"] = round(percentile(latencies, 0.50), 2)
            result["get_runs_p99_ms"] = round(percentile(latencies, 0.99), 2)

            # 3. concurrent claimers on independent ready jobs (1,000 distinct datasets per sweep)
            for i in range((2 * args.claims + 999) // 1000):
                body = json.dumps({"name": f"claims-{i}", "base": {"task": "reach", "data": {"trajectories": 7 + i}},
                                   "grid": {"data.data_seed": list(range(1000))}, "seeds": [0]})
                client.post("/sweeps", content=body, headers=headers).raise_for_status()
        with db.engine.begin() as connection:
            connection.execute(sa.text("ANALYZE"))
        # the jobs of stage 1 are ready too: claim --claims of the ready ones, one job per call,
        # then as many again in batches (a scheduler claims up to its free slots at once)
        for batch, label in ((1, "claims_per_s"), (args.batch, f"claims_per_s_batch{args.batch}")):
            claimed, elapsed = concurrent_claims(queue, args.claimers, args.claims, batch)
            assert len(claimed) == len(set(claimed)), "a job was claimed twice"
            result[label] = round(len(claimed) / elapsed, 1)
            result.setdefault("claims", len(claimed))
        result["claimers"] = args.claimers
        result["load_avg_1m"] = round(os.getloadavg()[0], 2)  # a shared machine slows every number
        return result
    finally:
        if db is not None:
            db.dispose()
