"""`hjepa runs`: list runs, filtered by sweep, status, spec fields and metric thresholds."""

from __future__ import annotations

import argparse
import json
import sys

from service.cli.pages import add_page_arguments, footer
from service.client import ApiError, Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sweep", type=int, help="only this sweep's runs")
    parser.add_argument("--status", choices=["queued", "running", "succeeded", "failed", "cancelled"])
    parser.add_argument("--owner", help="only this member's runs")
    parser.add_argument("--spec", action="append", default=[], metavar="PATH=VALUE",
                        help="spec field equals value, e.g. model.preset=nano (repeatable)")
    parser.add_argument("--metric", action="append", default=[], metavar="KEY>=NUMBER",
                        help="latest metric value passes a threshold, e.g. success_rate>=0.5 (repeatable)")
    add_page_arguments(parser)


def table(items: list[dict]) -> str:
    header = f"{'run':>6} {'sweep':>6} {'owner':<10} {'status':<10} {'seed':>5}  params / metrics"
    rows = []
    for run in items:
        params = " ".join(f"{k}={v}" for k, v in run["params"].items())
        metrics = " ".join(f"{k}={v:.4g}" for k, v in sorted(run["metrics"].items()))
        rows.append(f"{run['id']:>6} {run['sweep_id']:>6} {run['owner']:<10} {run['status']:<10} {run['seed']:>5}  "
                    f"{params}{'  | ' + metrics if metrics else ''}")
    return "\n".join([header, *rows])


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    try:
        page = client.runs(sweep_id=args.sweep, status=args.status, owner=args.owner, spec=args.spec,
                           metric=args.metric, limit=args.limit, offset=args.offset)
    except ApiError as error:
        print(f"hjepa runs: {error}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(page))
    else:
        print(table(page["items"]))
        print(footer(page, "runs"))
    return 0
