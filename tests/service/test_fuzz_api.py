"""Property-based fuzzing of the API from its own OpenAPI document, with schemathesis,
on PostgreSQL: every operation gets cases that fit its schema and cases that do not, sent with an
admin's token and with a member's. No answer may be a 5xx, every status must be one the operation
documents, and what a 2xx returns must match its documented schema and content type.

The default suite runs a bounded, reproducible sample (`FUZZ_EXAMPLES` cases per operation, mode and
member, derandomized); `scripts/test.sh --slow` runs over 10,000 fresh random cases
(HJEPA_FUZZ_CASES to change that)."""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from sqlalchemy import exc as sa_exc

from service.db import Database, upgrade
from tests.service.conftest import PG_URL, create_pg_database, drop_pg_database
from tests.service.helpers import YAML, make_user, sweep_yaml

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.generation import GenerationMode  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

FUZZ_EXAMPLES = 6  # per operation, generation mode and member in the default suite
SLOW_CASES = int(os.environ.get("HJEPA_FUZZ_CASES", "10000"))
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
MODES = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
NO_LIMITS = {"owner_reads_per_minute": 10**7, "owner_sweeps_per_hour": 10**7, "owner_runs_per_hour": 10**9,
             "owner_quota_runs": 10**9, "max_sweep_runs": 50}  # fuzzing is not abuse; 429 would hide the rest


@dataclass
class Fuzzed:
    app: object
    db: Database
    headers: dict[str, dict[str, str]]  # member -> Authorization
    protected_tokens: set[int]
    statuses: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)


@pytest.fixture(scope="module")
def fuzzed():
    from fastapi.testclient import TestClient

    from service.api.main import create_app
    from service.settings import Settings

    name = create_pg_database("hjepa_fuzz")
    url = PG_URL.format(name=name)
    db = None
    try:
        upgrade(url)
        db = Database(url)
        import tempfile

        with tempfile.TemporaryDirectory(prefix="hjepa-fuzz-") as data_dir:
            app = create_app(Settings(database_url=url, data_dir=data_dir, _env_file=None, **NO_LIMITS), db=db)
            members = {name: make_user(db, name, admin=name == "admin") for name in ("admin", "alice")}
            headers = {name: {"Authorization": f"Bearer {token}"} for name, (_, token) in members.items()}
            with TestClient(app) as client:  # something to find: a member's sweep, its runs and jobs
                assert client.post("/sweeps", content=sweep_yaml(), headers={**headers["alice"], **YAML}).status_code == 202
            from service.tables import ApiToken

            with db.read() as session:
                protected = set(session.scalars(ApiToken.__table__.select().with_only_columns(ApiToken.id)))
            yield Fuzzed(app, db, headers, protected)
    finally:
        if db is not None:
            db.dispose()
        drop_pg_database(name)


def fuzz(fuzzed: Fuzzed, examples: int, derandomize: bool) -> tuple[int, float]:
    """Run `examples` cases per operation, mode and member; (cases, seconds). Failures are
    collected, not raised, so one finding does not hide the others (and nothing is shrunk)."""
    schema = schemathesis.openapi.from_asgi("/openapi.json", fuzzed.app)
    cases = 0
    start = time.monotonic()
    for result in schema.get_all_operations():
        operation = result.ok()
        for mode in MODES if _has_inputs(operation) else MODES[:1]:
            for member in fuzzed.headers:
                cases += fuzz_operation(fuzzed, operation, mode, member, examples, derandomize)
    return cases, time.monotonic() - start


def _has_inputs(operation) -> bool:
    """Whether a case can break the operation's schema: parameters, a body, or a token to get wrong."""
    return bool(list(operation.iter_parameters()) or operation.body.items or operation.definition.raw.get("security"))


def fuzz_operation(fuzzed: Fuzzed, operation, mode: GenerationMode, member: str, examples: int,
                   derandomize: bool) -> int:
    headers = fuzzed.headers[member]
    cases = 0

    @settings(max_examples=examples, deadline=None, database=None, derandomize=derandomize,
              phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck), print_blob=False)
    @given(case=operation.as_strategy(generation_mode=mode))
    def one(case) -> None:
        nonlocal cases
        cases += 1
        if case.path_parameters and case.path_parameters.get("token_id") in fuzzed.protected_tokens:
            case.path_parameters["token_id"] = 10**9  # the fuzzers' own tokens stay valid
        try:
            response = case.call(headers=dict(headers))  # call() adds to the dict it is given
        except sa_exc.SQLAlchemyError as error:  # would have been a 5xx
            fuzzed.failures.append(f"{mode} {member} {operation.label}: {type(error).__name__}: {error}")
            return
        fuzzed.statuses[response.status_code] += 1
        try:
            case.validate_response(response, checks=CHECKS)
        except (AssertionError, BaseExceptionGroup) as error:  # a FailureGroup names each check that failed
            curl = case.as_curl_command(headers={"Authorization": "Bearer ..."})
            fuzzed.failures.append(f"{mode} {member} {operation.label} -> {response.status_code}: "
                                   f"{str(error)[:600]}\n    {curl[:400]}")

    one()
    return cases


def test_fuzzing_the_api_finds_no_5xx_and_no_undocumented_status(fuzzed):
    cases, seconds = fuzz(fuzzed, FUZZ_EXAMPLES, derandomize=True)
    print(f"\nschemathesis: {cases} cases in {seconds:.0f} s, statuses {dict(sorted(fuzzed.statuses.items()))}, "
          f"{len(fuzzed.failures)} failures")
    assert not fuzzed.failures, "\n".join(fuzzed.failures[:20])
    assert not any(status >= 500 for status in fuzzed.statuses)
    assert fuzzed.statuses[200] and fuzzed.statuses[422]  # it got past validation, and was refused too


@pytest.mark.slow
def test_fuzzing_ten_thousand_random_cases(fuzzed):
    operations = len(list(schemathesis.openapi.from_asgi("/openapi.json", fuzzed.app).get_all_operations()))
    cases = seconds = 0
    while cases < SLOW_CASES:  # hypothesis stops early on operations with few distinct inputs: top up
        per_test = math.ceil(1.1 * (SLOW_CASES - cases) / (operations * len(MODES) * len(fuzzed.headers)))
        more, took = fuzz(fuzzed, per_test, derandomize=False)
        cases, seconds = cases + more, seconds + took
    print(f"\nschemathesis: {cases} cases over {operations} operations in {seconds:.0f} s, "
          f"statuses {dict(sorted(fuzzed.statuses.items()))}, {len(fuzzed.failures)} failures")
    assert not fuzzed.failures, "\n".join(fuzzed.failures[:20])


def test_a_taken_member_name_is_a_documented_409(fuzzed):
    """The first finding of the 10,000-case run: POST /users answered an undocumented 409."""
    from fastapi.testclient import TestClient

    with TestClient(fuzzed.app) as client:
        response = client.post("/users", json={"name": "alice"}, headers=fuzzed.headers["admin"])
        assert response.status_code == 409 and response.json()["detail"][0]["loc"] == ["body", "name"]
        assert "409" in client.get("/openapi.json").json()["paths"]["/users"]["post"]["responses"]


# Hand-made bodies that random generation is unlikely to hit, each once on every operation that takes
# a body, with no token, an admin's and a member's: never a 5xx, always a documented status.
LONG_INTEGER = "1" * 4301  # one digit past Python's int(str) limit: a ValueError where JSON is parsed
HAND_MADE = {
    "4,301-digit integer": ('{"name": "x", "label": "y", "seeds": [' + LONG_INTEGER + '], "sweep_id": ' + LONG_INTEGER + "}",
                            "application/json"),
    "4,301-digit integer in YAML": ("name: x\nbase: {task: reach}\nseeds: [" + LONG_INTEGER + "]\n", "application/yaml"),
    "NaN literal": ('{"name": "x", "config": {"tolerance": NaN}, "sweep_id": 1}', "application/json"),
    "1e999": ('{"name": "x", "config": {"tolerance": 1e999}, "sweep_id": 1}', "application/json"),
    "deep nesting": ("[" * 5000 + "]" * 5000, "application/json"),
    "invalid UTF-8": (b'{"name": "\xff\xfe"}', "application/json"),
    "NUL in text": ('{"name": "a\\u0000b", "label": "\\u0000"}', "application/json"),
    "boolean as text": ('{"name": "x", "is_admin": "true"}', "application/json"),
    "not JSON": ("{'name': 'x'", "application/json"),
    "wrong media type": ("name=x", "application/x-www-form-urlencoded"),
}


def test_hand_made_bodies_on_every_operation_with_a_body_are_never_a_5xx(fuzzed):
    from fastapi.testclient import TestClient

    sent = Counter()
    with TestClient(fuzzed.app) as client:
        operations = client.get("/openapi.json").json()["paths"]
        with_body = [(path, method, operation) for path, methods in operations.items()
                     for method, operation in methods.items() if "requestBody" in operation]
        assert ("/users", "post") in {(p, m) for p, m, _ in with_body}
        for path, method, operation in with_body:
            url = path.replace("{user_id}", "1").replace("{sweep_id}", "1").replace("{run_id}", "1")
            for name, (body, media) in HAND_MADE.items():
                for member in (None, *fuzzed.headers):
                    headers = {"content-type": media, **(fuzzed.headers[member] if member else {})}
                    response = client.request(method.upper(), url, content=body, headers=headers)
                    sent[response.status_code] += 1
                    assert response.status_code < 500, (name, method, path, member, response.text[:300])
                    assert str(response.status_code) in operation["responses"], (name, method, path, response.status_code)
    print(f"\nhand-made: {sum(sent.values())} requests, statuses {dict(sorted(sent.items()))}")
    assert sent[422] and sent[401]  # refused for what they are, before and after authentication
