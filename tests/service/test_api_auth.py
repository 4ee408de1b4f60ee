"""The auth matrix: every mutating route answers 401 without a valid token, 403 to a member
without the right, and acts for the owner and for an admin. Tokens never reappear."""

from __future__ import annotations

import logging

import pytest
import sqlalchemy as sa

from service.tables import ApiToken
from tests.service.helpers import YAML, sweep_yaml


def sweep_of(client, member) -> dict:
    response = client.post("/sweeps", content=sweep_yaml(seeds="[0]", grid="{}"), headers={**member.headers, **YAML})
    assert response.status_code == 202, response.text
    return response.json()


def first_job(client, member, sweep_id: int) -> int:
    jobs = client.get("/jobs", headers=member.headers, params={"sweep_id": sweep_id}).json()["items"]
    return jobs[0]["id"]


def token_of(app, member) -> int:
    with app.state.db.read() as session:
        return session.scalar(sa.select(ApiToken.id).where(ApiToken.user_id == member.id))


# route -> how to build its path for a thing owned by `owner`; the request body if any
ROUTES = {
    "cancel sweep": lambda c, a, o: ("POST", f"/sweeps/{sweep_of(c, o)['sweep_id']}/cancel", None),
    "retry sweep": lambda c, a, o: ("POST", f"/sweeps/{sweep_of(c, o)['sweep_id']}/retry-failed", None),
    "cancel run": lambda c, a, o: ("POST", f"/runs/{sweep_of(c, o)['run_ids'][0]}/cancel", None),
    "retry run": lambda c, a, o: ("POST", f"/runs/{sweep_of(c, o)['run_ids'][0]}/retry", None),
    "cancel job": lambda c, a, o: ("POST", f"/jobs/{first_job(c, o, sweep_of(c, o)['sweep_id'])}/cancel", None),
    "create token": lambda c, a, o: ("POST", f"/users/{o.id}/tokens", {"label": "laptop"}),
    "revoke token": lambda c, a, o: ("DELETE", f"/tokens/{token_of(a, o)}", None),
}
OK = {"POST": (200, 201), "DELETE": (204,)}


def call(client, method, path, body, headers):
    return client.request(method, path, json=body, headers=headers)


@pytest.mark.parametrize("route", sorted(ROUTES))
def test_mutating_route_auth_matrix(client, app, members, route):
    alice, bob, admin = members["alice"], members["bob"], members["admin"]
    method, path, body = ROUTES[route](client, app, alice)
    for headers in ({}, {"Authorization": "Bearer hjp_not-a-token"}, {"Authorization": "Basic abc"}):
        response = call(client, method, path, body, headers)
        assert response.status_code == 401, (headers, response.text)
        assert response.headers["www-authenticate"] == "Bearer"
    assert call(client, method, path, body, bob.headers).status_code == 403  # not bob's
    assert call(client, method, path, body, alice.headers).status_code in OK[method]  # the owner's

    method, path, body = ROUTES[route](client, app, alice)  # a fresh target for the admin
    if route == "revoke token":
        with app.state.db.write() as session:  # alice's only token is revoked: give her another to revoke
            from service.auth import issue_token
            from service.tables import User
            issue_token(session, session.get(User, alice.id))
        path = f"/tokens/{max_token(app, alice)}"
    assert call(client, method, path, body, admin.headers).status_code in OK[method]


def max_token(app, member) -> int:
    with app.state.db.read() as session:
        return session.scalar(sa.select(sa.func.max(ApiToken.id)).where(ApiToken.user_id == member.id))


def test_creating_members_is_for_admins(client, members):
    assert client.post("/users", json={"name": "carol"}).status_code == 401
    assert client.post("/users", json={"name": "carol"}, headers=members["alice"].headers).status_code == 403
    response = client.post("/users", json={"name": "carol"}, headers=members["admin"].headers)
    assert response.status_code == 201 and response.json()["is_admin"] is False
    assert client.post("/users", json={"name": "carol"}, headers=members["admin"].headers).status_code == 409
    assert client.get("/users", headers=members["alice"].headers).status_code == 403
    assert [u["name"] for u in client.get("/users", headers=members["admin"].headers).json()] == [
        "admin", "alice", "bob", "carol"]


def test_submitting_and_reading_need_a_token(client, members):
    assert client.post("/sweeps", content=sweep_yaml(), headers=YAML).status_code == 401
    for path in ("/sweeps", "/runs", "/jobs", "/artifacts", "/users/me"):
        assert client.get(path).status_code == 401, path
        assert client.get(path, headers=members["bob"].headers).status_code == 200, path


def test_a_revoked_token_stops_working(client, members):
    alice = members["alice"]
    created = client.post(f"/users/{alice.id}/tokens", json={"label": "ci"}, headers=alice.headers).json()
    fresh = {"Authorization": f"Bearer {created['token']}"}
    assert client.get("/users/me", headers=fresh).json()["name"] == "alice"
    assert client.delete(f"/tokens/{created['id']}", headers=alice.headers).status_code == 204
    assert client.get("/users/me", headers=fresh).status_code == 401


def test_tokens_are_stored_hashed_and_never_shown_again(client, app, members, caplog):
    caplog.set_level(logging.DEBUG)
    alice = members["alice"]
    created = client.post(f"/users/{alice.id}/tokens", json={"label": "ci"}, headers=alice.headers).json()
    token = created["token"]
    listing = client.get(f"/users/{alice.id}/tokens", headers=alice.headers)
    client.get("/users/me", headers={"Authorization": f"Bearer {token}"})
    client.get("/runs", headers={"Authorization": f"Bearer {token}x"})
    assert token not in listing.text and "token_hash" not in listing.text
    assert [t["label"] for t in listing.json()] == ["", "ci"]
    with app.state.db.read() as session:
        stored = session.scalars(sa.select(ApiToken.token_hash)).all()
    assert token not in stored and all(len(h) == 64 for h in stored)
    assert token not in caplog.text and alice.token not in caplog.text
    # one member cannot list another's tokens
    assert client.get(f"/users/{alice.id}/tokens", headers=members["bob"].headers).status_code == 403


def test_a_member_name_taken_between_the_check_and_the_insert_is_a_409(client, members, app, monkeypatch):
    """Two admins creating one name at once: the second insert meets the unique index, not a 500."""
    if app.state.db.is_sqlite:
        pytest.skip("SQLite serialises writers, so the second insert cannot land between the check and the insert")
    from service import auth
    from service.tables import User

    create = auth.create_user

    def race(session, name, is_admin=False):
        with app.state.db.write() as other:  # the other request's insert lands first, in its own transaction
            other.add(User(name=name))
        return create(session, name, is_admin)

    monkeypatch.setattr(auth, "create_user", race)
    answer = client.post("/users", json={"name": "dora"}, headers=members["admin"].headers)
    assert answer.status_code == 409 and "dora" in answer.text
    monkeypatch.undo()
    names = [u["name"] for u in client.get("/users", headers=members["admin"].headers).json()]
    assert names.count("dora") == 1  # nothing half-written
