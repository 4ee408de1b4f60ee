"""`hjepa report SWEEP [SWEEP ...] --out DIR`: the paper's study of these sweeps as a page and its twin.

    hjepa report 3 --out report/            # report/report.html (self-contained), report/report.md
    hjepa report 3 4 5 6 7 --out study/     # one report over several sweeps (e.g. one per paper table)
    hjepa report 3 --out report/ --no-mlflow

Asks the service (`GET /sweeps/{id}/report?also=...&format=zip`, see service.report) and unpacks
its answer into DIR: report.html, report.md and report-files/ (the Markdown's images). The service
also logs the report to each sweep's MLflow experiment as a "report" run, unless --no-mlflow.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import zipfile
from pathlib import Path

from hjepa_core.cli.flags import add_json_flag
from service.client import ApiError, Client
from service.report.publish import write_files


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweeps", nargs="+", type=int, metavar="SWEEP", help="the sweeps to report on")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="write report.html, report.md and report-files/ here")
    parser.add_argument("--no-mlflow", action="store_true", help="do not log the report to the sweeps' MLflow "
                                                                 "experiments")
    add_json_flag(parser)
    parser.add_argument("--api-url", help="default: HJEPA_API_URL or http://127.0.0.1:8000")


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    try:
        response = client.report(args.sweeps, fmt="zip", mlflow=not args.no_mlflow)
        with zipfile.ZipFile(io.BytesIO(response.content)) as archive:
            written = write_files({name: archive.read(name) for name in archive.namelist()}, args.out)
    except (ApiError, ValueError, zipfile.BadZipFile) as error:
        print(f"hjepa report: {error}", file=sys.stderr)
        return 1
    pages = [path for path in written if path.parent == args.out.resolve()]
    images = len(written) - len(pages)
    if args.json:
        print(json.dumps({"pages": [str(p) for p in pages], "images": images, "files": [str(p) for p in written],
                          "report_key": response.headers.get("X-Report-Key"),
                          "mlflow": response.headers.get("X-Report-MLflow", "unknown")}, sort_keys=True))
        return 0
    for path in pages:
        print(path)
    print(f"{images} image(s) under {args.out / 'report-files'}; report key {response.headers.get('X-Report-Key')}; "
          f"MLflow: {response.headers.get('X-Report-MLflow', 'unknown')}")
    return 0
