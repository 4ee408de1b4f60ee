"""`hjepa demo`: the embedded demo, end to end on this machine.

For now it collects a small Reach and a small Push dataset into the local data dir
(`$HJEPA_DATA_DIR/data`, default `./.hjepa/data`) and prints their summaries. The demo is a list
of steps (`STEPS`) run in order over one shared `DemoContext`; later issues append steps
(train, evaluate, fit) that read what earlier ones left in the context.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hjepa_core.configs.data import DataConfig
from hjepa_core.data import Manifest, collect, dataset_dir, default_data_root, summary

DEMO_TASKS = ("reach", "push")
DEMO_TRAJECTORIES = 20  # per task: a couple of seconds of collection each


@dataclass
class DemoContext:
    """What the demo steps share: settings, and the outputs earlier steps produced."""

    data_root: Path
    data: DataConfig
    progress: bool = True
    datasets: dict[str, Path] = field(default_factory=dict)  # task -> dataset dir
    manifests: dict[str, Manifest] = field(default_factory=dict)  # task -> manifest


def collect_datasets(ctx: DemoContext) -> None:
    """Collect (or reuse) one dataset per demo task and print its summary."""
    for task in DEMO_TASKS:
        spec = ctx.data.collect_spec(task)
        out = dataset_dir(ctx.data_root, spec)
        manifest = collect(spec, out, progress=ctx.progress)
        ctx.datasets[task], ctx.manifests[task] = out, manifest
        print(summary(manifest, out))


STEPS: list[Callable[[DemoContext], None]] = [collect_datasets]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="dataset root (default: $HJEPA_DATA_DIR/data or ./.hjepa/data)")
    parser.add_argument("--trajectories", type=int, default=DEMO_TRAJECTORIES, help="trajectories per task")
    parser.add_argument("--episode-steps", type=int, default=DataConfig.model_fields["episode_steps"].default)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    data = DataConfig(trajectories=args.trajectories, episode_steps=args.episode_steps)
    ctx = DemoContext(data_root=args.data_dir or default_data_root(), data=data, progress=not args.quiet)
    for step in STEPS:
        step(ctx)
    return 0
