"""`hjepa token create|list|revoke`: API tokens of members.

Bootstrap: on a fresh deployment no admin exists yet, so

    hjepa token create --admin NAME

talks to the database directly (HJEPA_DATABASE_URL, default ./.hjepa/hjepa.db; migrating it
first): it creates the admin member NAME and prints its token. Once an admin exists, every
token command goes through the API with HJEPA_TOKEN: an admin creates members and tokens for
anyone (`--admin` makes the new member an admin); a member creates tokens for themself.

The token is printed once, alone on stdout (`export HJEPA_TOKEN=$(hjepa token create ...)`);
the service keeps only its SHA-256 hash.
"""

from __future__ import annotations

import argparse
import sys

from service.client import ApiError, Client
from service.db import display_url
from service.settings import Settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    create = actions.add_parser("create", help="create a token (and the member, if new)")
    create.add_argument("name", help="the member's name")
    create.add_argument("--admin", action="store_true",
                        help="the member is an admin; with no admin yet, bootstraps one directly in the database")
    create.add_argument("--label", default="", help="what the token is for, e.g. laptop")
    listing = actions.add_parser("list", help="list a member's tokens (never the tokens themselves)")
    listing.add_argument("name", help="the member's name")
    revoke = actions.add_parser("revoke", help="revoke a token by id")
    revoke.add_argument("token_id", type=int)
    for sub in (create, listing, revoke):
        sub.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def bootstrap_admin(settings: Settings, name: str, label: str) -> str | None:
    """Create the first admin directly in the database; None if an admin already exists."""
    from service import auth
    from service.db import Database, upgrade
    from service.tables import User

    upgrade(settings.database_url)
    db = Database(settings.database_url)
    try:
        with db.write() as session:
            if auth.admin_exists(session):
                return None
            user = session.query(User).filter_by(name=name).one_or_none()
            if user is None:
                user = auth.create_user(session, name, is_admin=True)
            user.is_admin = True
            _, token = auth.issue_token(session, user, label or "bootstrap")
            return token
    finally:
        db.dispose()


def _user_id(client: Client, name: str, create_as_admin: bool | None = None) -> int:
    me = client.me()
    if me["name"] == name and create_as_admin is not True:
        return me["id"]
    found = client.users(name=name)
    if found:
        return found[0]["id"]
    if create_as_admin is None:
        raise ApiError(404, f"no member named {name!r}")
    user = client.create_user(name, admin=create_as_admin)
    print(f"created member {name!r}" + (" (admin)" if create_as_admin else ""), file=sys.stderr)
    return user["id"]


def run(args: argparse.Namespace, client: Client | None = None, settings: Settings | None = None) -> int:
    settings = settings or Settings()
    if args.action == "create" and args.admin and client is None and settings.token is None:
        token = bootstrap_admin(settings, args.name, args.label)
        if token is not None:
            print(f"bootstrapped admin {args.name!r} in {display_url(settings.database_url)}", file=sys.stderr)
            print(token)
            return 0
        print("an admin exists already: set HJEPA_TOKEN to an admin's token to create more", file=sys.stderr)
        return 1
    client = client or Client.from_settings(settings, api_url=args.api_url)
    try:
        if args.action == "create":
            user_id = _user_id(client, args.name, create_as_admin=args.admin)
            print(client.create_token(user_id, args.label)["token"])
        elif args.action == "list":
            for token in client.tokens(_user_id(client, args.name)):
                state = f"revoked {token['revoked_at']}" if token["revoked_at"] else "active"
                print(f"{token['id']:>5}  {token['label'] or '-':<20} created {token['created_at']}  {state}")
        else:
            client.revoke_token(args.token_id)
            print(f"revoked token {args.token_id}", file=sys.stderr)
    except ApiError as error:
        print(f"hjepa token: {error}", file=sys.stderr)
        return 1
    return 0
