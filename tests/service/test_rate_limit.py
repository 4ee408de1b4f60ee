"""Per-member hourly limits on submissions and created runs: 429 with Retry-After.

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


def test_a_refused_submission_costs_no_validation_and_no_expansion(limited, members, monkeypatch):
    """The rate is checked against the grid's declared size before the spec is validated or
    expanded: a member looping into 429s with 2,000-run sweeps cost 0.65 s of CPU per request."""
    from hjepa_core.configs.sweep import SweepSpec
    from service import sweeps

    alice = members["alice"]
    expanded, validated = [], []
    real_plan, real_validate = sweeps.plan_sweep, SweepSpec.model_validate
    monkeypatch.setattr(sweeps, "plan_sweep", lambda spec: expanded.append(spec.size) or real_plan(spec))
    monkeypatch.setattr(SweepSpec, "model_validate",
                        classmethod(lambda cls, *a, **k: validated.append(1) or real_validate(*a, **k)))
    with limited(owner_runs_per_hour=6) as client:
        first = client.post("/sweeps", content=FOUR_RUNS, headers={**alice.headers, **YAML, "Idempotency-Key": "k1"})
        assert first.status_code == 202 and expanded == [4] and len(validated) == 1
        refused = _submit(client, alice)  # 4 + 4 runs > 6
        assert refused.status_code == 429 and refused.json()["detail"][0]["loc"] == ["body", "grid"]
        assert expanded == [4] and len(validated) == 1  # refused before either
        replay = client.post("/sweeps", content=FOUR_RUNS, headers={**alice.headers, **YAML, "Idempotency-Key": "k1"})
        assert replay.status_code == 202 and replay.json()["replayed"]  # an accepted request's replay still answers
        assert replay.json()["sweep_id"] == first.json()["sweep_id"] and expanded == [4]
