"""What the list commands (`hjepa runs`, `hjepa sweeps`) share: paging flags and the page footer."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError


def add_page_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--limit", type=int, default=50, help="at most this many rows")
    parser.add_argument("--offset", type=int, default=0, help="skip this many rows first")
    add_json_flag(parser)
    parser.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def footer(page: dict[str, Any], noun: str) -> str:
    """`3 of 40 runs (from 10)`."""
    return f"{len(page['items'])} of {page['total']} {noun}" + (f" (from {page['offset']})" if page["offset"] else "")


def print_page(command: str, args: argparse.Namespace, fetch: Callable[[], dict[str, Any]],
               table: Callable[[list[dict]], str], noun: str) -> int:
    """Fetch one page and print it (`--json`: as JSON; else the table and the footer); 1 on an API error."""
    try:
        page = fetch()
    except ApiError as error:
        print(f"hjepa {command}: {error}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(page))
    else:
        print(table(page["items"]))
        print(footer(page, noun))
    return 0
