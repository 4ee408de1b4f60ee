"""`hjepa runs`: list runs, filtered by sweep, status, spec fields and metric thresholds.

`--columns` picks what each row shows, by name: a run field (id, sweep_id, owner, status, seed), a
grid parameter (model.preset), a metric (success_rate, or eval/success_rate as MLflow names it:
`workers.metric_names`) or a stage's measured compute (train_cpu_s, collect_wall_s, evaluate_gpu_s;
the training's FLOPs are the metrics flops_per_step and flops_total). `--csv` writes the page as CSV,
the table `hjepa fit --csv` reads:

    hjepa runs --sweep 1 --limit 1000 --csv --columns params,trajectories,model.levels,success_rate > runs.csv
    hjepa runs --sweep 1 --columns id,model.preset,train_wall_s,train_cpu_s,flops_total,success_rate
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from typing import Any

from hjepa_core.cli.tables import render
from service.cli.pages import add_page_arguments, footer
from service.client import ApiError, Client
from workers.metric_names import stored_name


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sweep", type=int, help="only this sweep's runs")
    parser.add_argument("--status", choices=["queued", "running", "succeeded", "failed", "cancelled"])
    parser.add_argument("--owner", help="only this member's runs")
    parser.add_argument("--spec", action="append", default=[], metavar="PATH=VALUE",
                        help="spec field equals value, e.g. model.preset=nano (repeatable)")
    parser.add_argument("--metric", action="append", default=[], metavar="KEY>=NUMBER",
                        help="latest metric value passes a threshold, e.g. success_rate>=0.5 (repeatable)")
    parser.add_argument("--columns", type=lambda text: [c.strip() for c in text.split(",") if c.strip()],
                        metavar="A,B,...",
                        help="show these run fields, grid parameters, metrics or compute figures "
                             "(train_cpu_s, ...), by name")
    parser.add_argument("--csv", action="store_true", help="write the page as CSV (header row first)")
    add_page_arguments(parser)


def table(items: list[dict]) -> str:
    rows = []
    for run in items:
        params = " ".join(f"{k}={v}" for k, v in run["params"].items())
        metrics = " ".join(f"{k}={v:.4g}" for k, v in sorted(run["metrics"].items()))
        rows.append([run["id"], run["sweep_id"], run["owner"], run["status"], run["seed"],
                     f"{params}{'  | ' + metrics if metrics else ''}"])
    return render(["run", "sweep", "owner", "status", "seed", "params / metrics"], rows, right=["run", "sweep", "seed"])


RUN_FIELDS = ("id", "sweep_id", "owner", "status", "seed")


def cell(run: dict[str, Any], column: str) -> Any:
    """A run's value for `column`: a run field, else a grid parameter, else a metric, else a stage's
    measured compute ('' if it has none)."""
    if column in RUN_FIELDS:
        return run[column]
    if column in run["params"]:
        return run["params"][column]
    name = stored_name(column)  # `eval/success_rate` as MLflow names it: `success_rate`
    if name in run["metrics"]:
        return run["metrics"][name]
    return run.get("compute", {}).get(name, "")


def default_columns(items: list[dict]) -> list[str]:
    params = sorted({k for r in items for k in r["params"]})
    metrics = sorted({k for r in items for k in r["metrics"]})
    compute = sorted({k for r in items for k in r.get("compute", {})})
    return [*RUN_FIELDS, *params, *metrics, *compute]


def write_csv(items: list[dict], columns: list[str]) -> None:
    writer = csv.writer(sys.stdout)
    writer.writerow(columns)
    writer.writerows([cell(r, c) for c in columns] for r in items)


def column_table(items: list[dict], columns: list[str]) -> str:
    def text(value: Any) -> str:
        return f"{value:.4g}" if isinstance(value, float) else str(value)
    return render(columns, ([text(cell(r, c)) for c in columns] for r in items))


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    try:
        page = client.runs(sweep_id=args.sweep, status=args.status, owner=args.owner, spec=args.spec,
                           metric=args.metric, limit=args.limit, offset=args.offset)
        if args.sweep is not None and not page["total"]:
            client.sweep(args.sweep)  # no runs: say so if the sweep itself does not exist (404), as status does
    except ApiError as error:
        print(f"hjepa runs: {error}", file=sys.stderr)
        return 1
    items = page["items"]
    if args.json:
        print(json.dumps(page))
    elif args.csv:
        write_csv(items, args.columns or default_columns(items))
        if len(items) < page["total"]:
            print(f"hjepa runs: {footer(page, 'runs')}; raise --limit for the rest", file=sys.stderr)
    else:
        print(column_table(items, args.columns) if args.columns else table(items))
        print(footer(page, "runs"))
    return 0
