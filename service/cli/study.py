"""`hjepa study paper --scale cpu|paper [--dry-run]`: submit the paper's study, one sweep set per table.

    hjepa study paper --scale cpu --dry-run   # the sweeps, their runs and the distinct stage jobs
    hjepa study paper --scale cpu             # submit them all (study tag `paper-cpu`)
    hjepa study paper --scale paper           # Table VII and the paper presets, for a GPU cluster

The sweeps are `examples/paper/table*.yaml` at the chosen scale (`examples/paper/scales.yaml`, see
service.studies). Each is POSTed to the API under an Idempotency-Key derived from its document, so
submitting the study again shows the same sweeps. Runs the tables share are one job each: the service
creates a collect, train or evaluate job once per stage key and reuses it for every run that needs it.
Then `hjepa report ID [ID ...] --out DIR` fills the paper's tables from the printed sweep ids.
"""

from __future__ import annotations

import argparse
import json
import sys

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError, Client
from service.studies import SCALES, STUDIES, distinct_jobs, load_study


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("study", choices=sorted(STUDIES), help="the shipped study (examples/paper/)")
    parser.add_argument("--scale", choices=SCALES, required=True,
                        help="cpu: the CPU-scale study (docs/results.md#paper-study-at-cpu-scale); paper: Table VII settings for a GPU cluster")
    parser.add_argument("--dry-run", action="store_true", help="print the sweeps and the distinct jobs; submit nothing")
    add_json_flag(parser)
    parser.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    sweeps = load_study(args.study, args.scale)
    tag = sweeps[0].spec.study if sweeps else args.study
    jobs = distinct_jobs(sweeps)
    runs = sum(s.spec.size for s in sweeps)
    say = (lambda text: None) if args.json else print  # --json: one document at the end, nothing else on stdout
    say(f"study {args.study} at scale {args.scale} (tag {tag}): {len(sweeps)} sweeps, {runs} runs")
    for sweep in sweeps:
        grid = ", ".join(f"{path} {values}" for path, values in sweep.spec.grid.items()) or "no grid"
        say(f"  Table {sweep.table:<3} {sweep.spec.name}: {sweep.spec.size} runs ({grid}; seeds {sweep.spec.seeds})")
    say("distinct jobs (shared work counted once): "
        + ", ".join(f"{jobs.get(stage, 0)} {stage}" for stage in ("collect", "train", "evaluate")))
    document = {"study": args.study, "scale": args.scale, "tag": tag, "runs": runs, "distinct_jobs": jobs,
                "sweeps": [{"table": s.table, "name": s.spec.name, "runs": s.spec.size} for s in sweeps]}
    if args.dry_run:
        if args.json:
            print(json.dumps(document, sort_keys=True))
        return 0
    client = client or Client.from_settings(api_url=args.api_url)
    ids = []
    for sweep, shown in zip(sweeps, document["sweeps"]):
        try:
            created = client.submit_sweep(sweep.text, "json", idempotency_key=sweep.idempotency_key())
        except ApiError as error:
            print(f"hjepa study: {sweep.spec.name}: {error}", file=sys.stderr)
            return 1
        ids.append(created["sweep_id"])
        shown.update({key: created[key] for key in ("sweep_id", "replayed", "jobs_created", "jobs_reused")})
        note = " (already submitted: shown again)" if created["replayed"] else (
            f", {created['jobs_created']} new jobs, {created['jobs_reused']} shared with earlier work")
        say(f"sweep {created['sweep_id']} {sweep.spec.name}: {created['runs']} runs{note}")
    say(f"then: hjepa report {' '.join(map(str, ids))} --out paper-report")
    if args.json:
        print(json.dumps(document, sort_keys=True))
    return 0
