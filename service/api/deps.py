"""FastAPI dependencies: the database session, the authenticated member, settings.

`SessionDep` is a write session (SQLite: `BEGIN IMMEDIATE`) for mutating methods and a read
session for GET/HEAD; routes that change data call `session.commit()` themselves, anything
uncommitted is rolled back when the request ends. `get_or_404` is every route's look-up of a row by
id: the row, or a 404 naming it. Routes run no SQL of their own: they call the query modules
(`service.reads`, `service.auth`, ...).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated, TypeVar

from fastapi import Depends, Path, Query, Request, Security
from fastapi.exceptions import RequestValidationError
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from hjepa_core.configs.base import nul_problem
from service import auth
from service.api.errors import NotFound
from service.db import Database
from service.tables import MAX_ID, ApiToken, Artifact, Fit, Job, Run, Sweep, User
from service.settings import Settings

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
MAX_PAGE = 1000
MAX_OFFSET = 10_000_000


def get_db(request: Request) -> Database:
    return request.app.state.db


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def wake_services(request: Request) -> None:
    """Tell the services beside the API (the scheduler) that new jobs were queued."""
    for service in request.app.state.services:
        service.wake()


def refuse_nul_query(request: Request) -> None:
    """App-wide: a NUL in any query parameter is a 422 naming it (the database cannot compare
    text containing NUL, so it would otherwise surface as a 500)."""
    for name, value in request.query_params.multi_items():
        problem = nul_problem(name) or nul_problem(value)
        if problem:
            raise RequestValidationError([{"loc": ("query", name), "msg": problem, "type": "string_nul"}])


def get_session(request: Request, db: Annotated[Database, Depends(get_db)]) -> Iterator[Session]:
    session = db.session(write=request.method not in SAFE_METHODS)
    try:
        yield session
    finally:
        session.close()


# What a 404 calls each kind of row: `{"detail": "run 7 not found"}`.
NOT_FOUND_NAMES: dict[type, str] = {Run: "run", Sweep: "sweep", Job: "job", Artifact: "artifact", Fit: "fit",
                                    User: "user", ApiToken: "token"}
Row = TypeVar("Row")
Outcome = TypeVar("Outcome")


def get_or_404(session: Session, table: type[Row], ident: int) -> Row:
    """The row of `table` with primary key `ident`, or a 404 naming it."""
    row = session.get(table, ident)
    if row is None:
        raise NotFound(NOT_FOUND_NAMES[table], ident)
    return row


def change_owned(db: Database, user: User, table: type[Row], ident: int, change: Callable[[Session, Row], Outcome]) -> Outcome:
    """`change(session, row)` of the caller's own row (else a 404 or 403 naming it), in one transaction that
    `db.transact` repeats if PostgreSQL aborts it as a deadlock victim: cancel and retry change shared jobs that
    other members' submissions lock too."""

    def transaction(session: Session) -> Outcome:
        row = get_or_404(session, table, ident)
        auth.require_owner(user, row.owner_id, f"this {NOT_FOUND_NAMES[table]}")
        return change(session, row)

    return db.transact(transaction)


BEARER = HTTPBearer(auto_error=False, description="a member's API token (`hjepa token create`)")


def get_current_user(request: Request, db: Annotated[Database, Depends(get_db)],
                     _: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)] = None) -> User:
    """The member behind the bearer token (401 without a valid one). Its own short read
    transaction, so a route can do slow work before it opens a write transaction. A read counts
    against the member's `owner_reads_per_minute` (`service.api.read_limit`).
    (`BEARER` only documents the scheme in OpenAPI; the header is checked here.)"""
    with db.read() as session:
        user = auth.authenticate(session, request.headers.get("authorization"))
    if request.method in SAFE_METHODS:
        request.app.state.read_limiter.take(user.id, user.name)  # 429 + Retry-After past the member's rate
    return user


def get_admin(user: Annotated[User, Depends(get_current_user)]) -> User:
    auth.require_admin(user)
    return user


DatabaseDep = Annotated[Database, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
CurrentUser = Annotated[User, Depends(get_current_user)]
AdminUser = Annotated[User, Depends(get_admin)]

IdPath = Annotated[int, Path(ge=1, le=MAX_ID)]
OptionalId = Annotated[int | None, Query(ge=1, le=MAX_ID)]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE)]
Offset = Annotated[int, Query(ge=0, le=MAX_OFFSET)]
