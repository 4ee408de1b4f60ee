"""Members and their API tokens. Admins manage members; a member manages their own tokens."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from service import auth
from service.api.deps import AdminUser, CurrentUser, IdPath, SessionDep, get_or_404
from service.api.errors import Conflict
from service.api.limits import CheckedBodyRoute
from service.api.schemas import TokenCreate, TokenCreated, TokenOut, UserCreate, UserOut
from service.tables import ApiToken, User

router = APIRouter(tags=["users"], route_class=CheckedBodyRoute)


@router.get("/users/me", response_model=UserOut)
def me(user: CurrentUser) -> User:
    return user


@router.get("/users", response_model=list[UserOut])
def list_users(_: AdminUser, session: SessionDep, name: str | None = None) -> list[User]:
    return auth.list_users(session, name)


@router.post("/users", response_model=UserOut, status_code=status.HTTP_201_CREATED,
             responses={409: {"description": "a member of that name exists"}})
def create_user(body: UserCreate, _: AdminUser, session: SessionDep) -> User:
    try:
        return auth.add_member(session, body.name, body.is_admin)
    except auth.NameTaken:
        raise Conflict(("body", "name"), f"a member named {body.name!r} already exists") from None


def _user_for_tokens(session, caller: User, user_id: int) -> User:
    user = get_or_404(session, User, user_id)
    auth.require_owner(caller, user.id, "these tokens")
    return user


@router.post("/users/{user_id}/tokens", response_model=TokenCreated, status_code=status.HTTP_201_CREATED)
def create_token(user_id: IdPath, caller: CurrentUser, session: SessionDep, body: TokenCreate | None = None) -> dict:
    """A new token for the member (admins: for anyone). The token appears in this response only."""
    user = _user_for_tokens(session, caller, user_id)
    row, token = auth.issue_token(session, user, (body or TokenCreate()).label)
    session.commit()
    return {**TokenOut.model_validate(row).model_dump(), "token": token}


@router.get("/users/{user_id}/tokens", response_model=list[TokenOut])
def list_tokens(user_id: IdPath, caller: CurrentUser, session: SessionDep) -> list[ApiToken]:
    user = _user_for_tokens(session, caller, user_id)
    return auth.tokens_of(session, user.id)


@router.delete("/tokens/{token_id}", status_code=status.HTTP_204_NO_CONTENT)
def revoke_token(token_id: IdPath, caller: CurrentUser, session: SessionDep) -> Response:
    row = get_or_404(session, ApiToken, token_id)
    auth.require_owner(caller, row.user_id, "this token")
    auth.revoke_token(row)
    session.commit()
    return Response(status_code=status.HTTP_204_NO_CONTENT)


