"""`hjepa logs JOB`: the stored log of one job (what its stage printed, and its error if it failed)."""

from __future__ import annotations

import argparse
import json
import sys

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError, Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", type=int, help="job id (`hjepa status SWEEP` and the API's /jobs list them)")
    add_json_flag(parser)
    parser.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    try:
        text = client.job_log(args.job)
    except ApiError as error:
        print(f"hjepa logs: {error}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"job": args.job, "log": text}))
    else:
        sys.stdout.write(text if text.endswith("\n") or not text else text + "\n")
    return 0
