"""Planning speed: ms per action of the flat and hierarchical planners against the predictor-only bound.

At Table VII settings (CEM 64 samples x 4 elites x 3 iterations, horizon 8) on the CPU default model preset
(randomly initialised: speed does not depend on the weights), 64x64 pixels with frame stack 4:

- `flat_ms_per_action`, `hier_ms_per_action`: one `act()` of each planner (encode, sub-goal, CEM, scoring);
- `bound_ms_per_action`: exactly the batched level-1 predictor forward passes CEM needs per action,
  `iterations` rollouts of [samples, horizon] (samples x iterations x horizon predictor steps), timed in the
  same run;
- `ratio` = hier / bound (target <= 1.3), and `hier_ms_per_action` target <= 20 ms.

Medians over `--actions` timed actions after a warm-up, the three measurements interleaved so that
they share the machine's load. `--threads` sets torch's intra-op threads (an
evaluate job gets one CPU by default).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from hjepa_core.configs.model import DEFAULT_PRESET, ModelConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.models import HJEPA
from hjepa_core.planning import FlatPlanner, HierarchicalPlanner, ObservationStack

WARMUP = 5


def _interleaved_median_ms(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median ms of each function, timed in alternation so that all of them share the machine's load."""
    for _ in range(WARMUP):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(1000.0 * (time.perf_counter() - start))
    return {name: statistics.median(ts) for name, ts in times.items()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default=DEFAULT_PRESET, help=f"model preset (default {DEFAULT_PRESET})")
    parser.add_argument("--actions", type=int, default=50, help="timed actions per measurement")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    model = HJEPA(ModelConfig(preset=args.preset, obs_mode="pixels")).eval()
    k, size = model.frame_stack, model.image_size
    rng = np.random.default_rng(args.seed)

    def frame() -> dict[str, np.ndarray]:
        return {"pixels": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                "proprio": rng.normal(size=7).astype(np.float32)}

    history = ObservationStack.from_frames([frame() for _ in range(k)])
    goal = ObservationStack.repeat(frame(), k)
    cfg = PlannerConfig()
    cem = cfg.cem
    results: dict[str, float | int | str] = {"preset": args.preset, "samples": cem.samples, "elites": cem.elites,
                                             "iterations": cem.iterations, "horizon": cem.horizon,
                                             "threads": args.threads}
    planners = {}
    for name, planner_cls, kind in (("flat", FlatPlanner, "flat"), ("hier", HierarchicalPlanner, "hierarchical")):
        planners[name] = planner_cls(cfg.model_copy(update={"kind": kind}), model)
        planners[name].reset(goal, seed=args.seed)

    with torch.inference_mode():
        z1 = model.encode(history.batch()).expand(cem.samples, -1)
        token = model.lift(model.encode_goal(goal.batch()), 2, target=True).expand(cem.samples, -1)
        actions = torch.rand(cem.samples, cem.horizon, model.action_dim) * 2 - 1

    @torch.inference_mode()
    def predictor_passes() -> None:
        for _ in range(cem.iterations):
            model.rollout(z1, actions, token)

    timed = _interleaved_median_ms(
        {"flat": lambda: planners["flat"].act(history), "hier": lambda: planners["hier"].act(history),
         "bound": predictor_passes},
        args.actions,
    )
    for name, ms in timed.items():
        results[f"{name}_ms_per_action"] = ms
    results["ratio"] = results["hier_ms_per_action"] / results["bound_ms_per_action"]
    return results
