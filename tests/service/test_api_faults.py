"""Inputs that used to answer 500 (issue 18 §3): each now gets a 4xx naming the field, on both
databases, and writes nothing."""

from __future__ import annotations

import json

import pytest

from tests.service.helpers import YAML, row_counts, sweep_yaml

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
