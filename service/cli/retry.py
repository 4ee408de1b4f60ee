"""`hjepa retry sweep|run ID`: re-queue only what failed (and what waited on it)."""

from __future__ import annotations

import argparse
import json
import sys

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError, Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("kind", choices=["sweep", "run"])
    parser.add_argument("id", type=int)
    add_json_flag(parser)
    parser.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    try:
        outcome = client.retry(args.kind, args.id)
    except ApiError as error:
        print(f"hjepa retry: {error}", file=sys.stderr)
        return 1
    print(json.dumps(outcome, sort_keys=True) if args.json else f"re-queued {outcome['jobs']} jobs of {outcome['runs']} runs")
    return 0
