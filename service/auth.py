"""Bearer tokens and ownership checks.

A token is shown once, when created; the database keeps only its SHA-256 hash, so a leaked
database leaks no usable token. Missing or unknown token -> 401; a valid token without the
right to act -> 403. Admins may act on everything.
"""

from __future__ import annotations

import hashlib
import secrets

import sqlalchemy as sa
from sqlalchemy.orm import Session

from service.tables import ApiToken, User

TOKEN_PREFIX = "hjp_"
TOKEN_BYTES = 32


class AuthError(Exception):
    """The caller is not authenticated (HTTP 401)."""


class PermissionDenied(Exception):
    """The caller is authenticated but may not do this (HTTP 403)."""


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)


def create_user(session: Session, name: str, is_admin: bool = False) -> User:
    user = User(name=name, is_admin=is_admin)
    session.add(user)
    session.flush()
    return user


def issue_token(session: Session, user: User, label: str = "") -> tuple[ApiToken, str]:
    """Create a token for `user`; returns the row and the plain token (the only time it exists)."""
    token = new_token()
    row = ApiToken(user_id=user.id, token_hash=hash_token(token), label=label)
    session.add(row)
    session.flush()
    return row, token


def authenticate(session: Session, authorization: str | None) -> User:
    """The user behind an `Authorization: Bearer <token>` header, or AuthError."""
    if not authorization:
        raise AuthError("missing Authorization header (expected 'Bearer <token>')")
    scheme, _, token = authorization.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise AuthError("Authorization header must be 'Bearer <token>'")
    row = session.scalar(sa.select(ApiToken).where(ApiToken.token_hash == hash_token(token.strip())))
    if row is None or row.revoked_at is not None:
        raise AuthError("invalid or revoked token")
    return row.user


def require_admin(user: User) -> None:
    if not user.is_admin:
        raise PermissionDenied("admin rights required")


def require_owner(user: User, owner_id: int, what: str) -> None:
    """Members act on their own things; admins on everything."""
    if not user.is_admin and user.id != owner_id:
        raise PermissionDenied(f"{what} belongs to another member")


def admin_exists(session: Session) -> bool:
    return session.scalar(sa.select(sa.exists().where(User.is_admin.is_(True)))) or False
