"""Per-member hourly limits on submissions and created runs (issue 18 §4): 429 with Retry-After.

The quota counts only unfinished runs, so a member looping submit-then-cancel was unlimited, and
each expansion cost CPU that other members' requests waited for."""

from __future__ import annotations

from datetime import timedelta

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from service.api.main import create_app
from service.tables import Sweep, utcnow
from tests.service.helpers import YAML, row_counts, sweep_yaml

FOUR_RUNS = sweep_yaml()  # 2 fractions x 2 seeds


@pytest.fixture
def limited(settings, db):
    def make(**limits) -> TestClient:
        return TestClient(create_app(settings.model_copy(update=limits), db=db))
    return make


def _submit(client, member):
    return client.post("/sweeps", content=FOUR_RUNS, headers={**member.headers, **YAML})


def test_submissions_per_hour_are_limited_even_when_cancelled(limited, members, db):
    alice, bob = members["alice"], members["bob"]
    with limited(owner_sweeps_per_hour=2) as client:
        for _ in range(2):
            created = _submit(client, alice)
            assert created.status_code == 202
            assert client.post(f"/sweeps/{created.json()['sweep_id']}/cancel", headers=alice.headers).status_code == 200
        before = row_counts(db)
        refused = _submit(client, alice)
        assert refused.status_code == 429, refused.text
        assert 3500 <= int(refused.headers["retry-after"]) <= 3600
        assert refused.json()["detail"][0]["type"] == "rate_limited"
        assert row_counts(db) == before
        assert _submit(client, bob).status_code == 202  # another member's rate is their own
        with db.write() as session:  # an hour later the window has moved on
            session.execute(sa.update(Sweep).values(created_at=utcnow() - timedelta(hours=1, minutes=1)))
        assert _submit(client, alice).status_code == 202


def test_runs_created_per_hour_are_limited(limited, members):
    alice = members["alice"]
    with limited(owner_runs_per_hour=6) as client:
        assert _submit(client, alice).status_code == 202
        refused = _submit(client, alice)
        assert refused.status_code == 429
        assert refused.json()["detail"][0]["loc"] == ["body", "grid"] and "runs created" in refused.json()["detail"][0]["msg"]
        assert int(refused.headers["retry-after"]) > 0
