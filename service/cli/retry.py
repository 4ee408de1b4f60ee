"""`hjepa retry sweep|run ID`: re-queue only what failed (and what waited on it)."""

from __future__ import annotations

import argparse
import json

from service.cli.outcome import add_target_arguments, call
from service.client import Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_target_arguments(parser, ["sweep", "run"])


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    outcome = call("retry", args, client, lambda api: api.retry)
    if outcome is None:
        return 1
    print(json.dumps(outcome, sort_keys=True) if args.json else f"re-queued {outcome['jobs']} jobs of {outcome['runs']} runs")
    return 0
