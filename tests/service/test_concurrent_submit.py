"""Members submitting at the same time: no deadlock surfaces as a 500.

Two members' submissions of overlapping sweeps revive and promote the same shared jobs while each
holds its own quota lock. With `FOR UPDATE` on the member's users row, that lock conflicted with
the KEY SHARE lock a foreign-key check takes, and PostgreSQL aborted one side as a deadlock.
"""

from __future__ import annotations

import threading
from collections import Counter

import httpx
import psycopg
import pytest
import sqlalchemy as sa
from sqlalchemy.exc import OperationalError

from service import sweeps
from service.tables import Sweep
from tests.service.helpers import YAML, served, sweep_yaml

ROUNDS = 12  # submit-then-cancel per client; 4 clients: about 100 requests, a few seconds
CLIENTS_PER_MEMBER = 2


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_the_quota_lock_does_not_block_foreign_key_checks(db, members):
    """The quota lock must coexist with the KEY SHARE lock that inserting a referencing row takes."""
    alice = members["alice"].user
    with db.write() as holder:
        sweeps.lock_member(holder, alice)  # holds alice's quota lock until the block ends
        with psycopg.connect(db.url.replace("postgresql+psycopg", "postgresql"), autocommit=True) as other:
            # NOWAIT: with FOR UPDATE this raised LockNotAvailable at once instead of waiting
            other.execute("SELECT id FROM users WHERE id = %s FOR KEY SHARE NOWAIT", (alice.id,))


@pytest.mark.parametrize("db_url", ["sqlite", "postgresql"], indirect=True)
def test_a_deadlock_victim_is_retried_as_a_whole(app, client, members, monkeypatch):
    real = sweeps.store_sweep
    calls = []

    def deadlock_once(session, *args, **kwargs):
        stored = real(session, *args, **kwargs)  # written, then aborted: the retry must start over
        calls.append(stored.sweep_id)
        if len(calls) == 1:
            raise OperationalError("UPDATE jobs", {}, psycopg.errors.DeadlockDetected("deadlock detected"))
        return stored

    monkeypatch.setattr(sweeps, "store_sweep", deadlock_once)
    response = client.post("/sweeps", content=sweep_yaml(), headers={**members["alice"].headers, **YAML})
    assert response.status_code == 202, response.text
    assert len(calls) == 2
    with app.state.db.read() as session:
        assert session.scalar(sa.select(sa.func.count()).select_from(Sweep)) == 1


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_concurrent_members_submitting_overlapping_sweeps_never_get_a_500(app, members):
    statuses: Counter[int] = Counter()
    lock = threading.Lock()

    def submitter(port: int, member, index: int) -> None:
        # overlapping grids: every client shares collect and train jobs with the other member's
        grid = "{data.fraction: [0.25, 0.5, 0.75]}" if index % 2 else "{data.fraction: [0.5, 0.75, 1.0]}"
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=member.headers, timeout=60) as http:
            for _ in range(ROUNDS):
                created = http.post("/sweeps", content=sweep_yaml(grid=grid, seeds="[0, 1]"), headers=YAML)
                seen = [created.status_code]
                if created.status_code == 202:  # cancel, so the next submit revives the shared jobs
                    seen.append(http.post(f"/sweeps/{created.json()['sweep_id']}/cancel").status_code)
                with lock:
                    statuses.update(seen)

    with served(app) as port:
        threads = [threading.Thread(target=submitter, args=(port, members[name], i))
                   for name in ("alice", "bob") for i in range(CLIENTS_PER_MEMBER)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(120)
    assert not any(thread.is_alive() for thread in threads)
    assert not [code for code in statuses if code >= 500], statuses
    assert statuses[202] == ROUNDS * CLIENTS_PER_MEMBER * 2, statuses


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_a_member_looping_submit_then_cancel_hits_the_hourly_limit_exactly_and_others_are_served(settings, db, members):
    """The probe's loop: one member's two clients submit and cancel as fast as they can, past the hourly
    limit, while another member submits and reads. The limit holds exactly under the race (each
    submission is counted under the member's lock), the refused ones write nothing, and nobody gets a 5xx."""
    from service.api.main import create_app

    limit = 6
    app = create_app(settings.model_copy(update={"owner_sweeps_per_hour": limit}), db=db)
    statuses: dict[str, Counter[int]] = {"alice": Counter(), "bob": Counter()}
    lock = threading.Lock()

    def client(port: int, name: str, rounds: int, reads: bool) -> None:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=members[name].headers, timeout=60) as http:
            for i in range(rounds):
                seen = []
                if reads:
                    seen.append(http.get("/runs", params={"limit": 5}).status_code)
                created = http.post("/sweeps", content=sweep_yaml(grid=f"{{data.fraction: [0.{i + 1}]}}"), headers=YAML)
                seen.append(created.status_code)
                if created.status_code == 202:
                    seen.append(http.post(f"/sweeps/{created.json()['sweep_id']}/cancel").status_code)
                with lock:
                    statuses[name].update(seen)

    with served(app) as port:
        threads = [threading.Thread(target=client, args=(port, "alice", ROUNDS, False)) for _ in range(2)]
        threads.append(threading.Thread(target=client, args=(port, "bob", 4, True)))
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(120)
    assert not any(thread.is_alive() for thread in threads)
    alice, bob = statuses["alice"], statuses["bob"]
    assert not [code for code in alice | bob if code >= 500], statuses
    assert alice[202] == limit and alice[429] == 2 * ROUNDS - limit and alice[200] == limit, alice  # 200s: cancels
    assert bob == Counter({200: 8, 202: 4}), bob  # 4 reads, 4 submissions, 4 cancels
    with db.read() as session:
        owners = session.execute(sa.select(Sweep.owner_id, sa.func.count()).group_by(Sweep.owner_id)).all()
    assert dict(owners) == {members["alice"].id: limit, members["bob"].id: 4}  # the refused wrote nothing
