"""Closed-loop evaluation speed: episodes per second, batched (lockstep) against sequential, in one run.

An evaluate stage of `--episodes` Push episodes in state mode (`evaluation.batched` true, then false, on the same
spec and model), for the flat and the hierarchical planner at Table VII's CEM settings, with a freshly
initialised model of `--preset` (speed does not depend on the weights). Only the episodes are measured: the
probe, held-out prediction windows, plan diversity and media are off. Each repeat times both modes back to
back, alternating which goes first, so that a busy shared machine slows both alike; the figures are medians
over `--repeats`, and `<planner>_ratio` is the median of the per-repeat batched / sequential ratios. It also
checks that both modes played the same episodes (`<planner>_same_success`, same final distances within 1e-6).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.evaluation import EvalConfig, EvalSpec, ProbeConfig
from hjepa_core.configs.model import DEFAULT_PRESET, ModelConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.envs.tabletop import STATE_DIM
from hjepa_core.evaluation.evaluate import evaluate_model
from hjepa_core.models import HJEPA

PLANNERS = ("flat", "hierarchical")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default=DEFAULT_PRESET, help=f"model preset (default {DEFAULT_PRESET})")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per evaluation")
    parser.add_argument("--episode-steps", type=int, default=100, help="steps per Push episode")
    parser.add_argument("--repeats", type=int, default=3, help="timed evaluations per mode and planner")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (evaluation.torch_threads)")
    parser.add_argument("--seed", type=int, default=0)


def spec(kind: str, args: argparse.Namespace, batched: bool) -> EvalSpec:
    evaluation = EvalConfig(episodes=args.episodes, media_episodes=0, diversity_goals=0, prediction_windows=0,
                            torch_threads=args.threads, probe=ProbeConfig(states=0), batched=batched)
    env = EnvConfig(task="push", obs_mode="state", episode_steps=args.episode_steps)
    return EvalSpec(env=env, planner=PlannerConfig(kind=kind, device="cpu"), evaluation=evaluation, seed=args.seed)


def timed(spec_: EvalSpec, model: HJEPA) -> tuple[float, dict]:
    start = time.perf_counter()
    result = evaluate_model(spec_, model)
    return spec_.evaluation.episodes / (time.perf_counter() - start), result


def run(args: argparse.Namespace) -> dict:
    torch.manual_seed(args.seed)
    model = HJEPA(ModelConfig(preset=args.preset, obs_mode="state", state_dim=STATE_DIM)).eval()
    out: dict[str, float | int | str | bool] = {
        "task": "push", "obs_mode": "state", "preset": args.preset, "model": "freshly initialised",
        "episodes": args.episodes, "episode_steps": args.episode_steps, "repeats": args.repeats, "threads": args.threads,
    }
    for kind in PLANNERS:
        rates: dict[bool, list[float]] = {True: [], False: []}
        ratios, same = [], True
        for repeat in range(args.repeats):
            results = {}
            for batched in ((True, False) if repeat % 2 == 0 else (False, True)):
                rate, results[batched] = timed(spec(kind, args, batched), model)
                rates[batched].append(rate)
            ratios.append(rates[True][-1] / rates[False][-1])
            same &= results[True]["success_rate"] == results[False]["success_rate"] and bool(np.isclose(
                results[True]["final_distance_mean"], results[False]["final_distance_mean"], rtol=0, atol=1e-6))
        out[f"{kind}_batched_episodes_per_s"] = round(statistics.median(rates[True]), 4)
        out[f"{kind}_sequential_episodes_per_s"] = round(statistics.median(rates[False]), 4)
        out[f"{kind}_ratio"] = round(statistics.median(ratios), 3)
        out[f"{kind}_same_success"] = same
    out["load_avg_1m"] = round(os.getloadavg()[0], 2)  # how busy the shared machine was at the end
    return out
