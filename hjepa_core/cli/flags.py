"""Help texts for flags that set a config field: what the field means (its description), its default,
and where it sits in a YAML spec, so that `--help` speaks to the user and stays in step with the configs."""

from __future__ import annotations

import argparse

from pydantic import BaseModel

JSON_HELP = "print one JSON document on one line, the only thing on stdout (for scripts); messages go to stderr"


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    """`--json`, meaning the same on every command that has it (JSON_HELP)."""
    parser.add_argument("--json", action="store_true", help=JSON_HELP)


def field_help(config: type[BaseModel], name: str, spec_path: str | None = None) -> str:
    """`"optimizer steps (default 3000; spec: train.steps)"` for `TrainConfig`'s `steps`."""
    field = config.model_fields[name]
    text = field.description or name.replace("_", " ")
    notes = []
    if not field.is_required() and field.default_factory is None and field.default not in (None, False):
        notes.append(f"default {field.default}")
    if spec_path:
        notes.append(f"spec: {spec_path}")
    return f"{text} ({'; '.join(notes)})" if notes else text
