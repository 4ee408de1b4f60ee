"""`hjepa fit`: fit the scaling law (Eq. 15) to a table of runs.

    hjepa fit --csv runs.csv --target success --transform 1-x --factors P,D,L --episodes episodes
    hjepa fit --csv chinchilla.csv --target loss --factors "Model Size,Training FLOP" --json

Prints the parameters with their bootstrap intervals; `--json` prints one JSON object instead
(keys: params, effects, r2, n_points, warnings, convergence, loo_rmse, ...).

    hjepa fit 3                                  # sweep 3 through the API: 1 - success_rate over P, D, L
    hjepa fit 3 --factors P,D --bootstrap 2000 --plot fit.png --json

`hjepa fit SWEEP` asks the service (HJEPA_API_URL, HJEPA_TOKEN) to fit a stored sweep's succeeded
runs (`POST /fits`, see service.fits) and prints the same table; the fit is stored there too.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import TARGET_TRANSFORMS, FitInputError, ScalingFit, fit_scaling_law, plot_fit

if TYPE_CHECKING:
    from service.client import Client

EXIT_USAGE = 2
CSV_DEFAULT_TRANSFORM = "x"
SWEEP_DEFAULT_TARGET = "success_rate"  # what the service fits by default (service.fits.SUCCESS_METRIC)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", nargs="?", type=int, metavar="SWEEP",
                        help="fit this stored sweep through the API (instead of --csv)")
    parser.add_argument("--csv", type=Path, help="table of runs, one row per run, a header row of column names")
    parser.add_argument("--target", help="column fitted as y (after --transform); a sweep: metric, default "
                                         f"{SWEEP_DEFAULT_TARGET}")
    parser.add_argument("--factors", help="comma-separated factor columns, e.g. P,D,L; a sweep: P, D, L, "
                                          "spec.PATH or metric names, default P,D,L")
    parser.add_argument("--transform", choices=sorted(TARGET_TRANSFORMS),
                        help="y = transform(target); default x for --csv, 1-x (Eq. 15) for a sweep")
    weighting = parser.add_mutually_exclusive_group()
    weighting.add_argument("--weights", help="column of explicit positive row weights")
    weighting.add_argument(
        "--episodes", help="column of evaluation episodes per run: rows weighted by n / (p (1 - p))"
    )
    defaults = ScalingFitConfig()
    parser.add_argument("--bootstrap", type=int, default=defaults.n_bootstrap, help="resamples of the runs")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--confidence", type=float, default=defaults.confidence)
    parser.add_argument("--no-loo", action="store_true", help="skip the leave-one-out refits")
    parser.add_argument("--plot", type=Path, help="also write the per-factor plot to this PNG file")
    parser.add_argument("--json", action="store_true", help="print one JSON object (the last line)")
    parser.add_argument("--api-url", help="a sweep: default HJEPA_API_URL or http://127.0.0.1:8000")


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    if args.csv is None:
        return _fit_sweep(args, client)
    if args.sweep is not None:
        return _usage("give either SWEEP or --csv FILE, not both")
    if not args.target or not args.factors:
        return _usage("--csv needs --target COLUMN and --factors A,B,...")
    try:
        table = read_csv_table(args.csv)
    except OSError as exc:
        return _usage(f"cannot read {args.csv}: {exc.strerror or exc}")
    try:
        config = ScalingFitConfig(
            n_bootstrap=args.bootstrap, seed=args.seed, confidence=args.confidence, leave_one_out=not args.no_loo
        )
        fit = fit_scaling_law(
            table,
            args.target,
            [f.strip() for f in args.factors.split(",") if f.strip()],
            transform=args.transform or CSV_DEFAULT_TRANSFORM,
            weights=args.weights,
            episodes=args.episodes,
            config=config,
        )
    except ValueError as exc:  # FitInputError and pydantic's ValidationError both are ValueErrors
        return _usage(str(exc))
    if args.plot:
        args.plot.write_bytes(plot_fit(fit))
    if args.json:
        print(json.dumps(fit.to_dict(), sort_keys=True))
    else:
        print(format_fit(fit))
    return 0


def _fit_sweep(args: argparse.Namespace, client: Client | None = None) -> int:
    """Fit a stored sweep's runs through the API (POST /fits) and print the stored fit."""
    if args.sweep is None:
        return _usage("fitting a sweep needs the service: give SWEEP (a stored sweep's id), "
                      "or --csv FILE to fit a table")
    if args.weights or args.episodes:
        return _usage("--weights and --episodes name CSV columns; a sweep's runs are weighted by their "
                      "evaluation episodes")
    from service.client import ApiError
    from service.client import Client as ApiClient

    config: dict[str, Any] = {"n_bootstrap": args.bootstrap, "seed": args.seed, "confidence": args.confidence,
                              "leave_one_out": not args.no_loo}
    request: dict[str, Any] = {"sweep_id": args.sweep, "config": config}
    if args.target:
        request["target"] = args.target
    if args.factors:
        request["factors"] = [f.strip() for f in args.factors.split(",") if f.strip()]
    if args.transform:
        request["transform"] = args.transform
    client = client or ApiClient.from_settings(api_url=args.api_url)
    try:
        stored = client.create_fit(request)
        if args.plot and stored["plot_url"]:
            args.plot.write_bytes(client.fit_plot(stored["id"]))
    except ApiError as error:
        print(f"hjepa fit: {error}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({**stored["fit"], "fit_id": stored["id"], "sweep_id": stored["sweep_id"],
                          "run_ids": stored["run_ids"]}, sort_keys=True))
        return 0
    selection = stored["selection"]
    print(f"fit {stored['id']} of sweep {stored['sweep_id']}: {selection['used']} of {selection['matched']} "
          f"runs ({', '.join(f'{n} {s}' for s, n in selection['by_status'].items())})")
    print(format_fit_dict(stored["fit"]))
    mlflow = stored["mlflow"]
    logged = f"run {mlflow['run_id']}" if mlflow.get("logged") else f"not logged ({mlflow.get('error')})"
    print(f"\nMLflow: {logged}")
    if stored.get("plot_note"):
        print(stored["plot_note"])
    return 0


def _usage(message: str) -> int:
    print(f"hjepa fit: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def read_csv_table(path: Path) -> dict[str, list[Any]]:
    """Columns of a CSV file; numeric cells become floats, empty cells NaN, other text stays text."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        if not reader.fieldnames:
            raise FitInputError(f"{path} has no header row")
        columns: dict[str, list[Any]] = {name: [] for name in reader.fieldnames}
        for row in reader:
            for name in reader.fieldnames:
                columns[name].append(_cell(row.get(name)))
    return columns


def _cell(text: str | None) -> Any:
    if text is None or not text.strip():
        return math.nan
    try:
        return float(text)
    except ValueError:
        return text


def format_fit(fit: ScalingFit) -> str:
    """A readable table of the parameters with intervals, the diagnostics and the warnings."""
    return format_fit_dict(fit.to_dict())


def format_fit_dict(d: dict[str, Any]) -> str:
    """format_fit of a fit's JSON form (`ScalingFit.to_dict()`, or a fit the API stored)."""
    y = f"1 - {d['target']}" if d["transform"] == "1-x" else d["target"]
    level = f"{d['confidence']:.0%}"
    lines = [
        f"fit of {y} = epsilon + sum a_F F^-alpha_F over {', '.join(d['factors'])}",
        f"{d['n_points']} runs, {d['n_bootstrap']} bootstrap resamples, {level} percentile intervals",
        "",
        f"{'parameter':<24}{'value':>12}{'lo':>12}{'hi':>12}",
    ]
    for name, est in d["params"].items():
        if not est["identified"]:
            lines.append(f"{name:<24}{'unidentified':>12}")
        else:
            lines.append(f"{name:<24}{_fmt(est['value'])}{_fmt(est['lo'])}{_fmt(est['hi'])}")
    for factor, est in d["effects"].items():
        lines.append(f"{'effect_' + factor:<24}{_fmt(est['value'])}{_fmt(est['lo'])}{_fmt(est['hi'])}  ({est['note']})")
    conv = d["convergence"]
    lines += [
        "",
        f"R^2 {_fmt(d['r2'], 0).strip()} (unweighted {_fmt(d['r2_unweighted'], 0).strip()})   "
        f"rmse {_fmt(d['rmse'], 0).strip()}   "
        f"leave-one-out rmse {_fmt(d['loo_rmse'], 0).strip()}",
        f"converged: {'yes' if conv['converged'] else 'NO'} ({conv['n_at_best']}/{conv['n_starts']} starts reach "
        f"the best objective; refits converged: bootstrap {_share(conv['bootstrap_converged_fraction'])}, "
        f"leave-one-out {_share(conv['loo_converged_fraction'])})",
    ]
    if d["warnings"]:
        lines += ["", "warnings:"] + [f"  - {w}" for w in d["warnings"]]
    return "\n".join(lines)


def _share(v: float | None) -> str:
    return "-" if v is None else f"{v:.0%}"


def _fmt(v: float | None, width: int = 12) -> str:
    return f"{'-':>{width}}" if v is None else f"{v:>{width}.4g}"
