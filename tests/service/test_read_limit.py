"""A per-member read limit: past HJEPA_OWNER_READS_PER_MINUTE authenticated GETs a
member gets 429 with Retry-After, other members and writes are unaffected, and the bucket refills."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from service.api.main import create_app
from service.api.read_limit import ReadLimiter
from service.sweeps import RateLimited
from tests.service.helpers import YAML, sweep_yaml

SQLITE = pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # the counts live in memory, not the database


@pytest.fixture
def limited(settings, db):
    def make(**limits) -> TestClient:
        return TestClient(create_app(settings.model_copy(update=limits), db=db))
    return make


@SQLITE
def test_reads_past_the_rate_are_429_with_retry_after(limited, members):
    alice, bob = members["alice"], members["bob"]
    with limited(owner_reads_per_minute=3) as client:
        for path in ("/users/me", "/runs", "/sweeps"):
            assert client.get(path, headers=alice.headers).status_code == 200
        refused = client.get("/runs", headers=alice.headers)
        assert refused.status_code == 429, refused.text
        assert int(refused.headers["retry-after"]) == 20  # one read regained every 60 / 3 s
        detail = refused.json()["detail"][0]
        assert detail["type"] == "rate_limited" and detail["loc"] == ["header", "authorization"]
        assert "read limit of 3 requests per minute" in detail["msg"]
        assert client.get("/runs", headers=bob.headers).status_code == 200  # bob's reads are his own
        # writes have their own (hourly) limits: a member out of reads may still submit
        assert client.post("/sweeps", content=sweep_yaml(), headers={**alice.headers, **YAML}).status_code == 202
        assert client.get("/health").status_code == 200  # no token, no member, no limit


@SQLITE
def test_a_bad_token_is_401_not_counted(limited, members):
    with limited(owner_reads_per_minute=1) as client:
        assert client.get("/runs", headers={"Authorization": "Bearer hj_nobody"}).status_code == 401
        assert client.get("/runs", headers=members["alice"].headers).status_code == 200


@SQLITE
def test_the_default_is_generous_enough_for_a_page_of_reads(client, members):
    for _ in range(50):
        assert client.get("/runs", headers=members["alice"].headers).status_code == 200


@SQLITE
def test_every_read_operation_documents_429(client):
    schema = client.get("/openapi.json").json()
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            if operation.get("security") and method == "get":
                assert "429" in operation["responses"], (method, path)


# -- the bucket itself, on a clock the test moves --------------------------------------------
class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_a_burst_of_a_minute_passes_then_the_rate_refills():
    clock = Clock()
    limiter = ReadLimiter(per_minute=6, clock=clock)  # one read every 10 s
    for _ in range(6):
        limiter.take(1, "alice")
    with pytest.raises(RateLimited) as refused:
        limiter.take(1, "alice")
    assert refused.value.retry_after_s == 10
    clock.now += 4
    assert limiter.wait_s(1) == pytest.approx(6)  # a refused read spends nothing: 4 s of the 10 are regained
    clock.now += 6
    limiter.take(1, "alice")
    clock.now += 3_600  # an idle hour refills only up to a minute's worth
    for _ in range(6):
        limiter.take(1, "alice")
    assert limiter.wait_s(1) > 0
    limiter.take(2, "bob")  # per key
