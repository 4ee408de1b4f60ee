"""Training speed of two checkouts of this code: the CPU recipe's `Trainer.step()` before and after a change.

`hjepa bench train` times the current code against its own bound; this one answers "how much faster is the
step than it was", which no bench of one checkout can. It collects one state-mode Push dataset (with the
current code) and starts two worker processes, one importing `hjepa_core` from `--before` (a checkout's
root, e.g. a `git worktree` of an older commit) and one from `--after` (default: this checkout). Each builds
the default recipe's `Trainer` (`micro`, batch 64, `TrainConfig`'s defaults, one torch thread) on that
dataset, runs `--warmup` steps, then both are driven in `--rounds` turns of `--steps-per-round` steps,
alternating which goes first, so that a shared machine's load falls on both alike. Only one process works
at a time.

Figures: medians over the turns of each side's wall and CPU milliseconds per step and its samples per
second; `speedup` is the median of the per-turn ratios (before's time / after's). The workers use only
`Trainer`, `TrainSpec`, `ModelConfig`, `TrainConfig` and `open_dataset`, so older checkouts run them too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SIDES = ("before", "after")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--before", type=Path, required=True, help="root of the checkout to compare against")
    parser.add_argument("--after", type=Path, default=REPO, help="root of the checkout measured (default: this one)")
    parser.add_argument("--trajectories", type=int, default=100, help="state-mode Push trajectories collected")
    parser.add_argument("--rounds", type=int, default=30, help="timed turns per side")
    parser.add_argument("--steps-per-round", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=20, help="untimed steps per side before the first turn")


def checkouts(args: argparse.Namespace) -> dict[str, Path]:
    """The two checkouts' roots, each checked before anything is collected or started."""
    roots = {side: getattr(args, side).resolve() for side in SIDES}
    for side, root in roots.items():
        if not (root / "hjepa_core").is_dir():
            raise ValueError(f"--{side}: {root} is not a checkout of this project (no hjepa_core/)")
    return roots


def start_worker(checkout: Path, dataset: Path, warmup: int) -> tuple[subprocess.Popen, int]:
    """This file as a worker process whose `hjepa_core` comes from `checkout`, and its recipe's batch size."""
    env = dict(os.environ, PYTHONPATH=str(checkout), OMP_NUM_THREADS="1")
    worker = subprocess.Popen(
        [sys.executable, __file__, "--worker", str(dataset), str(warmup)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=checkout,
    )
    ready = worker.stdout.readline().split()
    if ready[:1] != ["ready"]:
        raise RuntimeError(f"the training worker on {checkout} did not start (its stderr says why)")
    return worker, int(ready[1])


def turn(worker: subprocess.Popen, steps: int) -> tuple[float, float]:
    worker.stdin.write(f"{steps}\n")
    worker.stdin.flush()
    wall, cpu = json.loads(worker.stdout.readline())
    return wall, cpu


def run(args: argparse.Namespace) -> dict:
    from hjepa_core.configs.data import CollectSpec
    from hjepa_core.configs.env import EnvConfig
    from hjepa_core.data.collect import collect

    roots = checkouts(args)
    with tempfile.TemporaryDirectory(prefix="hjepa-bench-train-versions-") as tmp:
        dataset = Path(tmp)
        collect(CollectSpec(env=EnvConfig(task="push", obs_mode="state"), trajectories=args.trajectories,
                            shard_size=args.trajectories), dataset)
        started = {side: start_worker(root, dataset, args.warmup) for side, root in roots.items()}
        workers = {side: worker for side, (worker, _) in started.items()}
        batch = {side: size for side, (_, size) in started.items()}
        times: dict[str, list[tuple[float, float]]] = {side: [] for side in SIDES}
        try:
            for r in range(args.rounds):
                for side in SIDES if r % 2 == 0 else SIDES[::-1]:
                    times[side].append(turn(workers[side], args.steps_per_round))
        finally:
            for worker in workers.values():
                worker.stdin.close()
                worker.wait()
    out: dict[str, float | int | str] = {
        "before": str(args.before), "after": str(args.after), "rounds": args.rounds,
        "steps_per_round": args.steps_per_round, "dataset_trajectories": args.trajectories,
    }
    if batch["before"] != batch["after"]:  # samples per second would compare different steps
        out["batch_size_before"] = batch["before"]
    out["batch_size"] = batch["after"]
    for side, measured in times.items():
        wall = statistics.median(w for w, _ in measured)
        out[f"{side}_step_ms"] = round(1e3 * wall, 2)
        out[f"{side}_cpu_ms_per_step"] = round(1e3 * statistics.median(c for _, c in measured), 2)
        out[f"{side}_samples_per_s"] = round(batch[side] / wall, 1)
    out["speedup"] = round(statistics.median(b[0] / a[0] for b, a in zip(times["before"], times["after"])), 3)
    out["load_avg_1m"] = round(os.getloadavg()[0], 2)  # how busy the shared machine was at the end
    return out


def worker_main(dataset: str, warmup: int) -> None:
    """Build the default recipe's Trainer on `dataset` and say "ready BATCH_SIZE"; then, per line "N" on
    stdin, run N steps and print [wall s per step, CPU s per step]."""
    import torch

    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.configs.train import TrainConfig, TrainSpec
    from hjepa_core.data import open_dataset
    from hjepa_core.training import Trainer

    torch.set_num_threads(1)
    spec = TrainSpec(model=ModelConfig(obs_mode="state"), train=TrainConfig(steps=10**6))
    trainer = Trainer(spec, open_dataset(Path(dataset)))
    for _ in range(warmup):
        trainer.step()
    print("ready", spec.train.batch_size, flush=True)
    for line in sys.stdin:
        steps = int(line)
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(steps):
            trainer.step()
        print(json.dumps([(time.perf_counter() - wall) / steps, (time.process_time() - cpu) / steps]), flush=True)


if __name__ == "__main__" and sys.argv[1:2] == ["--worker"]:
    worker_main(sys.argv[2], int(sys.argv[3]))
