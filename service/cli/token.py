"""`hjepa token create|list|revoke|mlflow`: API tokens of members, and their MLflow accounts.

Bootstrap: on a fresh deployment no admin exists yet, so

    hjepa token create --admin NAME

talks to the database directly (HJEPA_DATABASE_URL, default hjepa.db in the data dir, found as the
server finds it: HJEPA_DATA_DIR, else the nearest .hjepa folder at or above the working directory,
else ./.hjepa; migrating it first): it creates the admin member NAME, prints its token, and says
which database it wrote to (and when that database is new, that no server has used it yet). Once an admin exists, every
token command goes through the API with HJEPA_TOKEN: an admin creates members and tokens for
anyone (`--admin` makes the new member an admin); a member creates tokens for themself.

The token is printed once, alone on stdout (`export HJEPA_TOKEN=$(hjepa token create ...)`);
the service keeps only its SHA-256 hash.

`hjepa token mlflow NAME` (an admin) gives the member NAME a read-only account of the same name on the
MLflow basic-auth app, or resets its password, and prints the password once, alone on stdout. It logs
in to MLflow as the service's account (HJEPA_MLFLOW_TRACKING_URI, _USERNAME, _PASSWORD) and asks the
API first that NAME is a member (service.mlflow_accounts).
"""

from __future__ import annotations

import argparse
import json
import sys

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError, Client
from service.db import describe_database, sqlite_file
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
    add_json_flag(listing)
    revoke = actions.add_parser("revoke", help="revoke a token by id")
    revoke.add_argument("token_id", type=int)
    mlflow = actions.add_parser("mlflow", help="create a member's read-only MLflow account, or reset its password")
    mlflow.add_argument("name", help="the member's name (the account gets the same)")
    for sub in (create, listing, revoke, mlflow):
        sub.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def bootstrap_admin(settings: Settings, name: str, label: str) -> str | None:
    """Create the first admin directly in the database; None if an admin already exists."""
    from service import auth
    from service.db import Database, upgrade

    upgrade(settings.database_url)
    db = Database(settings.database_url)
    try:
        with db.write() as session:
            return auth.bootstrap_admin(session, name, label or "bootstrap")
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
        path = sqlite_file(settings.database_url)
        fresh = path is not None and not path.exists()
        token = bootstrap_admin(settings, args.name, args.label)
        where = describe_database(settings)
        if token is not None:
            print(f"bootstrapped admin {args.name!r} in {where}", file=sys.stderr)
            if fresh:
                print("that database is new: no `hjepa serve` has used it yet. Start the server with the same data "
                      "dir (from this folder, or with the same HJEPA_DATA_DIR), or the token will be refused",
                      file=sys.stderr)
            print(token)
            return 0
        print(f"an admin exists already in {where}: set HJEPA_TOKEN to an admin's token to create more",
              file=sys.stderr)
        return 1
    client = client or Client.from_settings(settings, api_url=args.api_url)
    try:
        if args.action == "create":
            user_id = _user_id(client, args.name, create_as_admin=args.admin)
            print(client.create_token(user_id, args.label)["token"])
        elif args.action == "list":
            tokens = client.tokens(_user_id(client, args.name))
            if args.json:
                print(json.dumps(tokens, sort_keys=True))
            else:
                for token in tokens:
                    state = f"revoked {token['revoked_at']}" if token["revoked_at"] else "active"
                    print(f"{token['id']:>5}  {token['label'] or '-':<20} created {token['created_at']}  {state}")
        elif args.action == "revoke":
            client.revoke_token(args.token_id)
            print(f"revoked token {args.token_id}", file=sys.stderr)
        else:
            return mlflow_account(client, settings, args.name)
    except ApiError as error:
        print(f"hjepa token: {error}", file=sys.stderr)
        return 1
    return 0


def mlflow_account(client: Client, settings: Settings, name: str) -> int:
    from service.mlflow_accounts import AccountError, member_account

    if not client.users(name=name):  # an admin's call: a member gets 403
        raise ApiError(404, f"no member named {name!r}: `hjepa token create {name}` makes one")
    try:
        password, created = member_account(settings, name)
    except AccountError as error:
        print(f"hjepa token mlflow: {error}", file=sys.stderr)
        return 1
    done = "created MLflow account" if created else "reset the password of MLflow account"
    print(f"{done} {name!r} (reads every sweep, changes none): log in at {settings.mlflow_tracking_uri}",
          file=sys.stderr)
    print(password)
    return 0
