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

from service.tables import ApiToken, User, utcnow

TOKEN_PREFIX = "hjp_"
TOKEN_BYTES = 32


class AuthError(Exception):
    """The caller is not authenticated (HTTP 401)."""


class PermissionDenied(Exception):
    """The caller is authenticated but may not do this (HTTP 403)."""


class NameTaken(Exception):
    """A member of that name exists already."""


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)


def create_user(session: Session, name: str, is_admin: bool = False) -> User:
    user = User(name=name, is_admin=is_admin)
    session.add(user)
    session.flush()
    return user


def add_member(session: Session, name: str, is_admin: bool = False) -> User:
    """Create the member and commit; NameTaken if the name is in use, also when another transaction
    took it since the check (the unique index says so then)."""
    if find_user(session, name) is not None:
        raise NameTaken(name)
    try:
        user = create_user(session, name, is_admin)
        session.commit()
    except sa.exc.IntegrityError:
        session.rollback()
        raise NameTaken(name) from None
    return user


def find_user(session: Session, name: str) -> User | None:
    return session.scalar(sa.select(User).where(User.name == name))


def list_users(session: Session, name: str | None = None) -> list[User]:
    """Every member in id order, or the one named `name` (none if no such member)."""
    query = sa.select(User).order_by(User.id)
    if name is not None:
        query = query.where(User.name == name)
    return list(session.scalars(query))


def user_name(session: Session, user_id: int) -> str | None:
    return session.scalar(sa.select(User.name).where(User.id == user_id))


def tokens_of(session: Session, user_id: int) -> list[ApiToken]:
    return list(session.scalars(sa.select(ApiToken).where(ApiToken.user_id == user_id).order_by(ApiToken.id)))


def revoke_token(row: ApiToken) -> None:
    """Revoked once: revoking again keeps the first time."""
    row.revoked_at = row.revoked_at or utcnow()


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


def bootstrap_admin(session: Session, name: str, label: str) -> str | None:
    """The first admin: the member `name` (made one, or created) and a token of theirs; None if an
    admin exists already."""
    if admin_exists(session):
        return None
    user = find_user(session, name) or create_user(session, name, is_admin=True)
    user.is_admin = True
    _, token = issue_token(session, user, label)
    return token


def admin_exists(session: Session) -> bool:
    return session.scalar(sa.select(sa.exists().where(User.is_admin.is_(True)))) or False
