"""Inputs that used to answer 500: each now gets a 4xx naming the field, on both
databases, and writes nothing."""

from __future__ import annotations

import http.client
import json
from collections.abc import Iterator

import pytest
from sqlalchemy import exc as sa_exc

from service.api.errors import RETRY_AFTER_S

from tests.service.conftest import API_LIMITS
from tests.service.helpers import YAML, row_counts, served, sweep_yaml

JSON = {"content-type": "application/json"}
SWEEP = {"name": "s", "base": {"task": "reach"}, "seeds": [0]}


def _refused(response, status: int, loc: list) -> None:
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    assert any(d["loc"][:len(loc)] == loc for d in detail), detail
    assert all(d["msg"] for d in detail)


# -- NUL in any text -----------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "params", "loc"), [
    ("/runs", {"owner": "a\x00b"}, ["query", "owner"]),
    ("/sweeps", {"owner": "\x00"}, ["query", "owner"]),
    ("/users", {"name": "\x00"}, ["query", "name"]),
    ("/runs/1/metrics", {"key": "\x00"}, ["query", "key"]),
    ("/runs", {"spec": "planner.device=a\x00"}, ["query", "spec"]),
    ("/runs", {"spec": ["model.preset=nano", "planner.device=\x00"]}, ["query", "spec"]),
])
def test_nul_in_a_query_parameter_is_422(client, members, path, params, loc):
    _refused(client.get(path, params=params, headers=members["admin"].headers), 422, loc)


@pytest.mark.parametrize(("path", "body", "loc"), [
    ("/users/{admin}/tokens", {"label": "\x00"}, ["body", "label"]),
    ("/sweeps", {**SWEEP, "name": "a\x00b"}, ["body", "name"]),
    ("/sweeps", {**SWEEP, "base": {"task": "reach", "planner": {"device": "cp\x00u"}}},
     ["body", "base", "planner", "device"]),
    ("/sweeps", {**SWEEP, "grid": {"planner.de\x00vice": ["cpu"]}}, ["body", "grid"]),
    ("/fits", {"runs": {"owner": "a\x00b"}}, ["body", "runs", "owner"]),
    ("/fits", {"runs": {"spec": ["planner.device=\x00"]}}, ["body", "runs", "spec"]),
    ("/fits", {"sweep_id": 1, "name": "\x00"}, ["body", "name"]),
])
def test_nul_in_a_json_field_is_422_and_writes_nothing(client, app, members, path, body, loc):
    before = row_counts(app.state.db)
    response = client.post(path.format(admin=members["admin"].id), content=json.dumps(body),
                           headers={**members["admin"].headers, **JSON})
    _refused(response, 422, loc)
    assert "NUL" in json.dumps(response.json())
    assert row_counts(app.state.db) == before


def test_nul_in_a_yaml_sweep_is_422(client, members):
    response = client.post("/sweeps", content=sweep_yaml(name='"a\\0b"'), headers={**members["alice"].headers, **YAML})
    _refused(response, 422, ["body", "name"])


# -- deep nesting in a grid value ----------------------------------------------------------------
def _nested(depth: int) -> str:
    return "[" * depth + "0.5" + "]" * depth


@pytest.mark.parametrize("depth", [17, 60])
def test_deeply_nested_grid_value_is_422(client, app, members, depth):
    before = row_counts(app.state.db)
    body = json.dumps(SWEEP)[:-1] + ', "grid": {"data.fraction": [' + _nested(depth) + "]}}"
    response = client.post("/sweeps", content=body, headers={**members["alice"].headers, **JSON})
    _refused(response, 422, ["body", "grid"])
    assert "nested more than" in response.json()["detail"][0]["msg"]
    assert row_counts(app.state.db) == before


@pytest.mark.parametrize("depth", [100, 450, 500, 980, 5_000])
def test_deeply_nested_sweep_document_is_422(client, app, members, depth):
    body = json.dumps(SWEEP)[:-1] + ', "grid": {"data.fraction": [' + _nested(depth) + "]}}"
    response = client.post("/sweeps", content=body, headers={**members["alice"].headers, **JSON})
    _refused(response, 422, ["body"])
    assert "nested" in response.json()["detail"][0]["msg"] or "recursion" in response.json()["detail"][0]["msg"]


# -- non-finite numbers in run filters -----------------------------------------------------------
@pytest.mark.parametrize(("param", "value"), [
    ("spec", "data.fraction=1e999"), ("spec", "data.fraction=-1e999"),
    ("metric", "success_rate>=1e999"), ("metric", "success_rate<nan"),
])
def test_non_finite_run_filter_is_422(client, members, param, value):
    response = client.get("/runs", params={param: value}, headers=members["alice"].headers)
    _refused(response, 422, ["query", param])
    assert "finite" in response.json()["detail"][0]["msg"]


@pytest.mark.parametrize(("field", "value"), [("spec", "data.fraction=1e999"), ("metric", "success_rate>-1e999")])
def test_non_finite_fit_filter_is_422(client, members, field, value):
    response = client.post("/fits", json={"runs": {field: [value]}}, headers=members["alice"].headers)
    _refused(response, 422, ["body", "runs", field])
    assert "finite" in response.json()["detail"][0]["msg"]


def test_finite_spec_filter_still_matches(client, members):
    headers = {**members["alice"].headers, **YAML}
    assert client.post("/sweeps", content=sweep_yaml(), headers=headers).status_code == 202
    response = client.get("/runs", params={"spec": "data.fraction=0.5"}, headers=members["alice"].headers)
    assert response.status_code == 200 and response.json()["total"] == 2


# -- unexpected errors and database outages ------------------------------------------------------
def _broken(app, error: Exception) -> None:
    def boom() -> None:
        raise error

    app.add_api_route("/boom", boom)


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # nothing here depends on the database
def test_an_unexpected_error_is_a_json_500_and_the_connection_survives(app, members):
    _broken(app, RuntimeError("token=secret"))
    with served(app) as port:
        connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        connection.request("GET", "/boom")
        first = connection.getresponse()
        body = json.loads(first.read())
        assert first.status == 500 and body == {"detail": "internal server error"}
        assert (first.getheader("connection") or "").lower() != "close"
        connection.request("GET", "/users/me", headers=members["alice"].headers)  # same socket
        second = connection.getresponse()
        assert second.status == 200 and json.loads(second.read())["name"] == "alice"
        connection.close()


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_lost_database_connection_is_503_with_retry_after(app, client):
    _broken(app, sa_exc.OperationalError("SELECT 1", {}, Exception("server closed the connection unexpectedly")))
    response = client.get("/boom")
    assert response.status_code == 503 and int(response.headers["retry-after"]) > 0
    assert "database" in response.json()["detail"]


def test_database_outage_answers_503_on_data_endpoints(tmp_path):
    from fastapi.testclient import TestClient

    from service.api.main import create_app
    from service.settings import Settings

    nobody_listens = "postgresql+psycopg://postgres@127.0.0.1:1/none?connect_timeout=2"
    settings = Settings(database_url=nobody_listens, data_dir=tmp_path / "data")
    with TestClient(create_app(settings)) as client:
        for path in ("/runs", "/sweeps", "/users/me"):
            response = client.get(path, headers={"Authorization": "Bearer hj_whatever"})
            assert response.status_code == 503, (path, response.text)
            assert response.headers["retry-after"] == str(RETRY_AFTER_S)
        assert client.get("/health").status_code == 200


# -- body-parse errors on every JSON route -------------------------------------------------------
JSON_ROUTES = ["/users", "/users/{admin}/tokens", "/fits", "/sweeps"]


def _chunks(size: int) -> Iterator[bytes]:
    """A body streamed without Content-Length (chunked), so only the streaming limit sees its size."""
    yield b'{"name": "'
    for _ in range(size // 10_000):
        yield b"x" * 10_000
    yield b'"}'


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)  # refused before the database is asked
@pytest.mark.parametrize("path", JSON_ROUTES)
def test_oversized_chunked_body_is_413(client, members, path):
    response = client.post(path.format(admin=members["admin"].id), content=_chunks(API_LIMITS["max_body_bytes"] * 2),
                           headers={**members["admin"].headers, **JSON})
    _refused(response, 413, ["body"])


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
@pytest.mark.parametrize("path", JSON_ROUTES)
@pytest.mark.parametrize(("body", "word"), [
    (b'{"name": "\xff\xfe"}', "UTF-8"),
    (b"[" * 1_000 + b"]" * 1_000, "nested"),
    (b"[" * 20_000 + b"]" * 20_000, "nested"),  # deeper than json.loads can recurse
    (b'{"label": ' + b'{"a": ' * 70 + b"1" + b"}" * 71, "nested"),
])
def test_unreadable_json_body_is_422_at_the_body(client, app, members, path, body, word):
    before = row_counts(app.state.db)
    response = client.post(path.format(admin=members["admin"].id), content=body,
                           headers={**members["admin"].headers, **JSON})
    _refused(response, 422, ["body"])
    message = response.json()["detail"][0]["msg"]
    assert word in message or (word == "nested" and "recursion" in message), message  # sweeps say "recursion"
    assert row_counts(app.state.db) == before


# -- OpenAPI documents what every operation may answer -------------------------------------------
@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_every_operation_documents_its_error_codes(client):
    schema = client.get("/openapi.json").json()
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            codes = set(operation["responses"])
            assert "422" in codes, (method, path)  # every route checks its query string
            if operation.get("security"):
                assert {"401", "403", "404", "503"} <= codes, (method, path, codes)
            if "requestBody" in operation:
                assert "413" in codes, (method, path)


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_health_documents_422_and_answers_it(client):
    assert client.get("/health", params={"x": "\x00"}).status_code == 422


# -- numbers and booleans are what they are written as ------------------------------------------
@pytest.mark.parametrize(("body", "loc"), [
    ({**SWEEP, "base": {"task": "reach", "train": {"steps": True}}}, ["body", "base", "train", "steps"]),
    ({**SWEEP, "base": {"task": "reach", "train": {"steps": "4"}}}, ["body", "base", "train", "steps"]),
    ({**SWEEP, "base": {"task": "reach", "data": {"fraction": "0.5"}}}, ["body", "base", "data", "fraction"]),
    ({**SWEEP, "priority": "5"}, ["body", "priority"]),
    ({**SWEEP, "grid": {"train.steps": ["4", 8]}}, ["body", "grid"]),
])
def test_a_number_written_as_text_or_boolean_is_422(client, members, body, loc):
    response = client.post("/sweeps", json=body, headers=members["alice"].headers)
    _refused(response, 422, loc)


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
@pytest.mark.parametrize(("config", "field"), [({"n_bootstrap": "50"}, "n_bootstrap"), ({"n_bootstrap": True}, "n_bootstrap")])
def test_fit_config_numbers_are_strict(client, members, config, field):
    response = client.post("/fits", json={"sweep_id": 1, "config": config}, headers=members["alice"].headers)
    _refused(response, 422, ["body", "config", field])


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_numbers_written_as_numbers_still_pass(client, members):
    body = {**SWEEP, "base": {"task": "reach", "train": {"steps": 4}, "data": {"fraction": 1}}}
    assert client.post("/sweeps", json=body, headers=members["alice"].headers).status_code == 202
