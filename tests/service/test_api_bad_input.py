"""Every kind of bad input gets a 4xx naming the field, never a 500, and writes nothing."""

from __future__ import annotations

import json

import pytest

from tests.service.conftest import API_LIMITS
from tests.service.helpers import YAML, row_counts, sweep_yaml

JSON = {"content-type": "application/json"}
GOOD = {"name": "s", "base": {"task": "reach"}, "seeds": [0]}


def with_(**changes) -> str:
    body = json.loads(json.dumps(GOOD))
    for path, value in changes.items():
        *sections, name = path.split("__")
        target = body
        for section in sections:
            target = target.setdefault(section, {})
        target[name] = value
    return json.dumps(body)


# (body, headers, status, the loc the error must name)
SWEEP_CASES = {
    "malformed json": ('{"name": "s", "base": ', JSON, 422, ["body"]),
    "malformed yaml": ("name: s\nbase: {task: reach\n", YAML, 422, ["body"]),
    "empty body": ("", YAML, 422, ["body"]),
    "top-level list": ("[1, 2]", JSON, 422, ["body"]),
    "yaml alias": ("name: s\nbase: &b {task: reach}\nseeds: *b\n", YAML, 422, ["body"]),
    "nan": ('{"name": "s", "base": {"task": "reach", "data": {"fraction": NaN}}}', JSON, 422, ["body"]),
    "infinity in yaml": ("name: s\nbase: {task: reach, data: {fraction: .inf}}\n", YAML, 422,
                         ["body", "base", "data", "fraction"]),
    "not utf-8": (b"name: \xff\xfe", YAML, 422, ["body"]),
    "missing field": (json.dumps({"base": {"task": "reach"}}), JSON, 422, ["body", "name"]),
    "wrong type": (with_(seeds="zero"), JSON, 422, ["body", "seeds"]),
    "wrong nested type": (with_(base__train__steps="many"), JSON, 422, ["body", "base", "train", "steps"]),
    "unknown field": (with_(colour="red"), JSON, 422, ["body", "colour"]),
    "unknown nested field": (with_(base__model__widht=3), JSON, 422, ["body", "base", "model", "widht"]),
    "bad enum": (with_(base__task="fly"), JSON, 422, ["body", "base", "task"]),
    "bad nested enum": (with_(base__planner__kind="magic"), JSON, 422, ["body", "base", "planner", "kind"]),
    "unknown preset": (with_(base__model__preset="huge"), JSON, 422, ["body", "base", "model"]),
    "negative seed": (with_(seeds=[-1]), JSON, 422, ["body", "seeds", 0]),
    "repeated seeds": (with_(seeds=[1, 1]), JSON, 422, ["body", "seeds"]),
    "float seed": (with_(seeds=[1.5]), JSON, 422, ["body", "seeds", 0]),
    "absurd dataset": (with_(base__data__trajectories=10**12), JSON, 422, ["body", "base", "data", "trajectories"]),
    "absurd memory": (with_(base__resources__train__memory_mb=10**15), JSON, 422,
                      ["body", "base", "resources", "train", "memory_mb"]),
    "absurd image": (with_(base__data__image_size=100_000), JSON, 422, ["body", "base", "data", "image_size"]),
    "huge integer": (with_(base__evaluation__episodes=10**400), JSON, 422, ["body", "base", "evaluation", "episodes"]),
    "negative priority": (with_(priority=-10**6), JSON, 422, ["body", "priority"]),
    "unknown grid path": (with_(grid={"model.widht": [1, 2]}), JSON, 422, ["body", "grid"]),
    "bad grid value": (with_(grid={"data.fraction": [0.5, 7]}), JSON, 422, ["body", "grid"]),
    "grid not a list": (with_(grid={"data.fraction": 0.5}), JSON, 422, ["body", "grid", "data.fraction"]),
    "oversized grid": (with_(grid={"data.fraction": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]},
                             seeds=list(range(6))), JSON, 422, ["body", "grid"]),
    "oversized grid of bad values": (with_(grid={"data.fraction": [f"x{i}" for i in range(60)]}), JSON, 422,
                                     ["body", "grid"]),
    "conflicting field": (with_(base__env={"image_size": 48}), JSON, 422, ["body", "base"]),
    "unsupported media type": ("name: s", {"content-type": "image/png"}, 415, ["header", "content-type"]),
    "body too large": ("name: s\n# " + "x" * API_LIMITS["max_body_bytes"], YAML, 413, ["body"]),
}


@pytest.mark.parametrize("case", sorted(SWEEP_CASES))
def test_bad_sweep_is_refused_naming_the_field_and_writes_nothing(client, app, members, case):
    body, headers, status, loc = SWEEP_CASES[case]
    before = row_counts(app.state.db)
    response = client.post("/sweeps", content=body, headers={**members["alice"].headers, **headers})
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    assert any(d["loc"][:len(loc)] == loc for d in detail), detail
    assert all(d["msg"] for d in detail)
    assert row_counts(app.state.db) == before


def test_message_names_the_grid_path(client, members):
    response = client.post("/sweeps", content=with_(grid={"data.fraction": [0.5, 7]}),
                           headers={**members["alice"].headers, **JSON})
    assert "data.fraction[1]" in response.json()["detail"][0]["msg"]


def test_over_quota_is_refused_and_writes_nothing(client, app, members):
    alice = members["alice"]
    ten_seeds = sweep_yaml(grid="{data.fraction: [0.25, 0.5, 0.75, 1.0]}", seeds=str(list(range(10))))
    assert client.post("/sweeps", content=ten_seeds, headers={**alice.headers, **YAML}).status_code == 202
    before = row_counts(app.state.db)
    response = client.post("/sweeps", content=ten_seeds, headers={**alice.headers, **YAML})
    assert response.status_code == 429
    assert response.json()["detail"][0]["loc"] == ["body", "grid"] and "quota" in response.json()["detail"][0]["msg"]
    assert row_counts(app.state.db) == before
    # another member's quota is their own
    assert client.post("/sweeps", content=ten_seeds, headers={**members["bob"].headers, **YAML}).status_code == 202


@pytest.mark.parametrize(("method", "path", "kwargs", "status", "loc"), [
    ("GET", "/runs", {"params": {"status": "bogus"}}, 422, ["query", "status"]),
    ("GET", "/runs", {"params": {"limit": 0}}, 422, ["query", "limit"]),
    ("GET", "/runs", {"params": {"limit": 10**6}}, 422, ["query", "limit"]),
    ("GET", "/runs", {"params": {"offset": -1}}, 422, ["query", "offset"]),
    ("GET", "/runs", {"params": {"sweep_id": "x"}}, 422, ["query", "sweep_id"]),
    ("GET", "/runs", {"params": {"sweep_id": 10**30}}, 422, ["query", "sweep_id"]),
    ("GET", "/runs", {"params": {"spec": "model.nope=1"}}, 422, ["query", "spec"]),
    ("GET", "/runs", {"params": {"spec": "no-equals-sign"}}, 422, ["query", "spec"]),
    ("GET", "/runs", {"params": {"spec": "model.preset=[1]"}}, 422, ["query", "spec"]),
    ("GET", "/runs", {"params": {"metric": "success_rate~0.5"}}, 422, ["query", "metric"]),
    ("GET", "/runs", {"params": {"metric": "success_rate>=high"}}, 422, ["query", "metric"]),
    ("GET", "/runs/abc", {}, 422, ["path", "run_id"]),
    ("GET", "/runs/0", {}, 422, ["path", "run_id"]),
    ("GET", "/runs/99999999999999999999", {}, 422, ["path", "run_id"]),
    ("GET", "/runs/12345", {}, 404, None),
    ("GET", "/jobs", {"params": {"stage": "deploy"}}, 422, ["query", "stage"]),
    ("GET", "/jobs/2147483648", {}, 422, ["path", "job_id"]),
    ("POST", "/sweeps/77/cancel", {}, 404, None),
    ("POST", "/users", {"content": "{", "headers": JSON}, 422, ["body"]),
    ("POST", "/users", {"json": {"name": "x", "extra": 1}}, 422, ["body", "extra"]),
    ("POST", "/users", {"json": {"name": "has space"}}, 422, ["body", "name"]),
    ("POST", "/users", {"json": {"name": "ok", "is_admin": "maybe"}}, 422, ["body", "is_admin"]),
    ("POST", "/users", {"content": "[" * 100_000 + "]" * 100_000, "headers": JSON}, 413, ["body"]),
    ("POST", "/users", {"content": "[" * 20_000 + "]" * 20_000, "headers": JSON}, 422, ["body"]),  # too deep
    ("POST", "/users/1/tokens", {"json": {"label": 5}}, 422, ["body", "label"]),
    ("POST", "/sweeps", {"content": sweep_yaml(), "headers": {**YAML, "Idempotency-Key": "k" * 500}}, 422,
     ["header", "idempotency-key"]),
])
def test_bad_requests_elsewhere_are_4xx(client, app, members, method, path, kwargs, status, loc):
    before = row_counts(app.state.db)
    kwargs = dict(kwargs)
    headers = {**members["admin"].headers, **kwargs.pop("headers", {})}
    response = client.request(method, path, headers=headers, **kwargs)
    assert response.status_code == status, response.text
    if loc is not None:
        assert any(d["loc"][:len(loc)] == loc for d in response.json()["detail"]), response.json()
    assert row_counts(app.state.db) == before
