"""`hjepa cancel sweep|run|job ID`: stop work; work another member's live run needs goes on."""

from __future__ import annotations

import argparse
import json

from service.cli.outcome import add_target_arguments, call
from service.client import Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_target_arguments(parser, ["sweep", "run", "job"])


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    outcome = call("cancel", args, client, lambda api: api.cancel)
    if outcome is None:
        return 1
    if args.json:
        print(json.dumps(outcome, sort_keys=True))
    elif outcome.get("finished"):
        ended = "every run of it has" if args.kind == "sweep" else "it has"
        print(f"{args.kind} {args.id} has finished ({ended} ended): nothing to cancel, nothing changed")
    else:
        print(f"cancelled {outcome['runs']} runs and {outcome['jobs']} jobs")
    return 0
