"""`hjepa fit --csv`: fit the scaling law (Eq. 15) to a table of runs, locally.

    hjepa fit --csv runs.csv --target success --transform 1-x --factors P,D,L --episodes episodes
    hjepa fit --csv tests/data/chinchilla_approach3.csv --target loss --factors N,D --objective huber-log

`--objective wls` (the default) is weighted least squares on y, for a success or error rate;
`--objective huber-log` is Chinchilla's Approach 3 (Huber loss on log-residuals), for a loss.

Prints the parameters with their bootstrap intervals; `--json` prints one JSON object instead
(keys: params, effects, r2, n_points, warnings, convergence, loo_rmse, ...). The command and its
arguments are `service.cli.fit`, which also fits a stored sweep through the API; both print the
table of `format_fit_dict`.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

from hjepa_core.configs.scaling import ScalingFitConfig
from hjepa_core.scaling import FitInputError, ScalingFit, fit_scaling_law, plot_fit

EXIT_USAGE = 2
CSV_DEFAULT_TRANSFORM = "x"


def fit_csv(args: argparse.Namespace) -> int:
    """Fit the CSV table `args.csv` (arguments as `service.cli.fit.add_arguments` defines them)."""
    if not args.target or not args.factors:
        return usage("--csv needs --target COLUMN and --factors A,B,...")
    try:
        table = read_csv_table(args.csv)
    except OSError as exc:
        return usage(f"cannot read {args.csv}: {exc.strerror or exc}")
    try:
        config = ScalingFitConfig(
            objective=args.objective, n_bootstrap=args.bootstrap, seed=args.seed, confidence=args.confidence,
            leave_one_out=not args.no_loo,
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
        return usage(str(exc))
    if args.plot:
        args.plot.write_bytes(plot_fit(fit))
    if args.json:
        print(json.dumps(fit.to_dict(), sort_keys=True))
    else:
        print(format_fit(fit))
    return 0


def usage(message: str) -> int:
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
    objective = d.get("config", {}).get("objective", "wls")  # fits stored before the objective existed: wls
    lines = [
        f"fit of {y} = epsilon + sum a_F F^-alpha_F over {', '.join(d['factors'])} (objective {objective})",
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
