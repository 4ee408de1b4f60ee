"""`hjepa fits`: the stored scaling-law fits, newest first, with their exponents and R²."""

from __future__ import annotations

import argparse
from typing import Any

from service.cli.pages import add_page_arguments, print_page
from service.client import Client

EXPONENTS = ("alpha_P", "alpha_D", "alpha_L")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sweep", type=int, help="only the fits of this sweep")
    add_page_arguments(parser)


def _g(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def exponent(fit: dict[str, Any], name: str) -> str:
    """`alpha_P=0.31 [0.2, 0.45]`; an exponent the data cannot pin has no value (`identified` false)."""
    param = fit.get("params", {}).get(name)
    if param is None:
        return "-"
    if param["value"] is None:
        return f"{name} unidentified"
    return f"{name}={_g(param['value'])} [{_g(param['lo'])}, {_g(param['hi'])}]"


def table(items: list[dict]) -> str:
    header = f"{'fit':>5} {'sweep':>6} {'owner':<10} {'created':<19} {'runs':>5} {'R²':>6}  exponents"
    rows = []
    for item in items:
        fit = item["fit"]
        r2 = fit.get("r2")
        shown = "  ".join(exponent(fit, name) for name in EXPONENTS if name in fit.get("params", {}))
        rows.append(f"{item['id']:>5} {item['sweep_id'] or '-':>6} {item['owner']:<10} {item['created_at'][:19]:<19} "
                    f"{len(item['run_ids']):>5} {'-' if r2 is None else f'{r2:.3f}':>6}  {shown or '-'}")
    return "\n".join([header, *rows])


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    return print_page("fits", args, lambda: client.fits(sweep_id=args.sweep, limit=args.limit, offset=args.offset), table, "fits")
