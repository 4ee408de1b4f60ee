"""`hjepa submit SWEEP.yaml`: send a sweep spec (YAML or JSON) to the API."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError, Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", type=Path, help="the SweepSpec file (.yaml, .yml or .json)")
    parser.add_argument("--idempotency-key", help="resubmitting with the same key returns the same sweep")
    parser.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")
    add_json_flag(parser)


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    if not args.spec.is_file():
        print(f"hjepa submit: no such file: {args.spec}", file=sys.stderr)
        return 2
    fmt = "json" if args.spec.suffix.lower() == ".json" else "yaml"
    client = client or Client.from_settings(api_url=args.api_url)
    try:
        created = client.submit_sweep(args.spec.read_text(), fmt, args.idempotency_key)
    except ApiError as error:
        print(f"hjepa submit: {error}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(created))
    else:
        replay = " (already submitted under this idempotency key)" if created["replayed"] else ""
        print(f"sweep {created['sweep_id']}: {created['runs']} runs, {created['jobs_created']} new jobs, "
              f"{created['jobs_reused']} shared with earlier work{replay}")
    return 0
