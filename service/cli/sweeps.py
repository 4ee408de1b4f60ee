"""`hjepa sweeps`: list sweeps, newest first, with their runs per status."""

from __future__ import annotations

import argparse

from hjepa_core.cli.tables import render
from service.cli.pages import add_page_arguments, print_page
from service.client import Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--owner", help="only this member's sweeps")
    add_page_arguments(parser)


def table(items: list[dict]) -> str:
    rows = []
    for sweep in items:
        runs = " ".join(f"{status}={count}" for status, count in sorted(sweep["runs"].items()) if count)
        cancelled = " (cancelled)" if sweep["cancelled_at"] else ""
        rows.append([sweep["id"], sweep["owner"], sweep["created_at"][:19], sweep["name"], f"{runs or '-'}{cancelled}"])
    return render(["sweep", "owner", "created", "name", "runs"], rows, right=["sweep"])


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    return print_page("sweeps", args, lambda: client.sweeps(owner=args.owner, limit=args.limit, offset=args.offset), table, "sweeps")
