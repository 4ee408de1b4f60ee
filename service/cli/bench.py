"""`hjepa bench NAME [--json]`: run benchmarks/NAME.py and print its result as JSON."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil

import benchmarks
from hjepa_core.cli.flags import add_json_flag


def _names() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__) if not m.name.startswith("_"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name in _names():
        mod = importlib.import_module(f"benchmarks.{name}")
        p = sub.add_parser(name, help=(mod.__doc__ or name).strip().splitlines()[0])
        add_json_flag(p)
        mod.add_arguments(p)
        p.set_defaults(_bench=mod.run)


def run(args: argparse.Namespace) -> int:
    result = args._bench(args)
    if not args.json:
        for k, v in result.items():
            print(f"{k:>28}: {v}")
    print(json.dumps(result, sort_keys=True))
    return 0
