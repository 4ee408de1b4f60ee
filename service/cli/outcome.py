"""What `hjepa cancel` and `hjepa retry` share: the KIND ID arguments, and one call to the API's
control endpoint of that kind, whose outcome (runs and jobs changed) the command prints."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError, Client


def add_target_arguments(parser: argparse.ArgumentParser, kinds: Sequence[str]) -> None:
    parser.add_argument("kind", choices=list(kinds))
    parser.add_argument("id", type=int)
    add_json_flag(parser)
    parser.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def call(command: str, args: argparse.Namespace, client: Client | None,
         action: Callable[[Client], Callable[[str, int], dict[str, Any]]]) -> dict[str, Any] | None:
    """The outcome of `action(client)(kind, id)`; None once an API error is said on stderr."""
    client = client or Client.from_settings(api_url=args.api_url)
    try:
        return action(client)(args.kind, args.id)
    except ApiError as error:
        print(f"hjepa {command}: {error}", file=sys.stderr)
        return None
