"""`hjepa evaluate`: closed-loop evaluation of a checkpoint or a baseline; prints the metrics.

    hjepa evaluate --planner mpc --task push --episodes 20 --seeds 0 1 2 3 4
    hjepa evaluate --checkpoint runs/x/final.pt --planner hierarchical --seeds 0 1 2 3 4 --media-dir media/
    hjepa evaluate --config eval.yaml [--checkpoint CKPT]      # an EvalSpec as YAML (flags override it)
    hjepa evaluate --checkpoint runs/x/final.pt --split validation --seeds 1 --episodes 40   # for tuning

With a checkpoint, the env's task, observation mode and image size default to the checkpoint's. Each run
seed s evaluates episodes with seeds evaluation_seed(s, i) (never a training seed), or with `--split validation`
validation_run_seed(s, i), the range to tune on (disjoint from both); with several seeds the last lines give
each metric's mean and σ across seeds. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from hjepa_core.configs.env import TaskName
from hjepa_core.configs.evaluation import EvalSpec, Split
from hjepa_core.cli.flags import field_help
from hjepa_core.configs.planner import LEARNED_KINDS, Level2Mode, ObjectiveConfig, PlannerConfig, PlannerKind
from hjepa_core.devices import resolve_device
from hjepa_core.evaluation.evaluate import evaluate_model, load_checkpoint
from hjepa_core.evaluation.metrics import aggregate_seeds
from hjepa_core.logging import JsonlLogger

PLANNERS = list(PlannerKind.__args__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, help="a training checkpoint (needed by flat / hierarchical / proposal)")
    parser.add_argument("--planner", choices=PLANNERS, help="default: hierarchical (flat for a one-level checkpoint), mpc without a checkpoint")
    parser.add_argument("--level2", choices=list(Level2Mode.__args__),
                        help=field_help(PlannerConfig, "level2", "planner.level2"))
    parser.add_argument("--plain", action="store_true", help="the paper's plain CEM on the world model's energy: "
                        "no action proposal (planner.use_proposal: false)")
    parser.add_argument("--final-goal-weight", type=float, metavar="W",
                        help=field_help(ObjectiveConfig, "final_goal_weight", "planner.objective.final_goal_weight"))
    parser.add_argument("--subgoal-score", choices=["stride", "horizon"],
                        help=field_help(ObjectiveConfig, "subgoal_score", "planner.objective.subgoal_score"))
    parser.add_argument("--task", choices=list(TaskName.__args__), help="default: the checkpoint's task")
    parser.add_argument("--obs-mode", choices=["pixels", "state"], help="default: the checkpoint's, else state")
    parser.add_argument("--image-size", type=int, help="default: the checkpoint's (pixels mode)")
    parser.add_argument("--episode-steps", type=int, help="EnvConfig.episode_steps (default 100)")
    parser.add_argument("--episodes", type=int, help="episodes per seed (EvalConfig.episodes, default 20)")
    parser.add_argument("--media-episodes", type=int, help="GIFs per seed (EvalConfig.media_episodes)")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="run seeds (default: the spec's, 0)")
    parser.add_argument("--split", choices=list(Split.__args__), help="episode seeds: evaluation (the default, "
                        "what is reported) or validation (what is tuned on)")
    parser.add_argument("--config", type=Path, help="an EvalSpec YAML/JSON file; flags override its fields")
    parser.add_argument("--media-dir", type=Path, help="write rollout GIFs here (in state mode the camera is "
                        "rendered for them, never for the planner)")
    parser.add_argument("--log", type=Path, help="append per-episode and summary metrics to this JSONL file")


def _model_defaults(model: Any) -> dict[str, Any]:
    env = {"obs_mode": model.obs_mode}
    if model.obs_mode == "pixels":
        env["image_size"] = model.image_size
    task = getattr(model, "task", None)
    if task:
        env["task"] = task
    return env


def _default_kind(model: Any | None) -> str:
    if model is None:
        return "mpc"
    return "hierarchical" if model.levels >= 2 else "flat"


def spec_from_args(args: argparse.Namespace, model: Any | None) -> EvalSpec:
    """The EvalSpec of the config file (if any), the checkpoint's env defaults, then the flags."""
    data: dict[str, Any] = yaml.safe_load(args.config.read_text()) if args.config else {}
    env = {**(_model_defaults(model) if model is not None else {}), **data.get("env", {})}
    for flag, field in [("task", "task"), ("obs_mode", "obs_mode"), ("image_size", "image_size"),
                        ("episode_steps", "episode_steps")]:
        if getattr(args, flag) is not None:
            env[field] = getattr(args, flag)
    if "task" not in env:
        tasks = getattr(model, "tasks", ()) if model is not None else ()
        trained = f"; the checkpoint was trained on {' and '.join(tasks)}" if len(tasks) > 1 else "; the checkpoint does not name one"
        raise ValueError(f"env.task: give --task (reach, push or wall){trained}")
    planner = dict(data.get("planner", {}))
    planner["kind"] = args.planner or planner.get("kind") or _default_kind(model)
    if args.level2 is not None:
        planner["level2"] = args.level2
    if args.plain:
        planner["use_proposal"] = False
    for flag in ("final_goal_weight", "subgoal_score"):
        if getattr(args, flag) is not None:
            planner["objective"] = {**planner.get("objective", {}), flag: getattr(args, flag)}
    if planner["kind"] in LEARNED_KINDS and model is None:
        raise ValueError(f"planner.kind={planner['kind']!r} plans with a world model: give --checkpoint")
    evaluation = dict(data.get("evaluation", {}))
    for flag in ("episodes", "media_episodes"):
        if getattr(args, flag) is not None:
            evaluation[flag] = getattr(args, flag)
    if args.split is not None:
        data["split"] = args.split
    return EvalSpec.model_validate({**data, "env": env, "planner": planner, "evaluation": evaluation})


NOT_AVERAGED = {"seed", "episodes", "reads_state", "upper_bound"}  # settings and flags, not measurements


def _numeric(result: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in result.items()
            if isinstance(v, (int, float)) and k not in NOT_AVERAGED and not k.startswith("checkpoint_")}


def run(args: argparse.Namespace) -> int:
    try:
        model = load_checkpoint(args.checkpoint, "cpu") if args.checkpoint is not None else None
        spec = spec_from_args(args, model)
        if model is not None:
            model = model.to(resolve_device(spec.planner.device, "planner.device"))
    except (ValueError, ValidationError, OSError, yaml.YAMLError) as err:
        print(f"hjepa evaluate: {err}", file=sys.stderr)
        return 2
    seeds = args.seeds if args.seeds is not None else [spec.seed]
    try:  # every seed's spec first, so a seed out of its split's range fails before any episode runs
        seed_specs = {seed: EvalSpec.model_validate({**spec.model_dump(), "seed": seed}) for seed in seeds}
    except ValidationError as err:
        print(f"hjepa evaluate: {err}", file=sys.stderr)
        return 2
    reads = "reads simulator state" if spec.planner.reads_state else "observations only"
    print(f"evaluating planner={spec.planner.kind} ({reads}) on {spec.env.task} [{spec.env.obs_mode}], "
          f"{spec.evaluation.episodes} {spec.split} episodes x seeds {seeds}", flush=True)
    per_seed: dict[int, dict[str, float]] = {}
    last: dict[str, Any] = {}
    for seed, seed_spec in seed_specs.items():
        logger = JsonlLogger(args.log) if args.log else None
        media = args.media_dir / f"seed_{seed}" if args.media_dir else None
        try:
            last = evaluate_model(seed_spec, model, logger, media)
        except (ValueError, ValidationError) as err:
            print(f"hjepa evaluate: {err}", file=sys.stderr)
            return 2
        per_seed[seed] = _numeric(last)
        print(f"seed {seed}: success {last['success_rate']:.2f} (ever {last['ever_success_rate']:.2f}), "
              f"final distance {last['final_distance_mean']:.3f} m, {last['plan_ms_per_action']:.1f} ms/action", flush=True)
    summary: dict[str, Any] = {"planner": spec.planner.kind, "task": spec.env.task, "split": spec.split,
                               "reads_state": spec.planner.reads_state,
                               "upper_bound": bool(last.get("upper_bound")), "episodes_per_seed": spec.evaluation.episodes}
    if model is not None:
        summary.update(checkpoint=str(args.checkpoint), checkpoint_task=last.get("checkpoint_task"),
                       checkpoint_step=last.get("checkpoint_step"), checkpoint_collapsed=last.get("checkpoint_collapsed"))
    summary.update(aggregate_seeds(per_seed))
    for key in ("success_rate", "ever_success_rate", "final_distance_mean", "plan_ms_per_action", "plan_diversity"):
        if f"{key}_mean" in summary:
            print(f"{key:>24}: {summary[f'{key}_mean']:.4f} ± {summary[f'{key}_std']:.4f} (σ over {len(seeds)} seeds)")
    print(json.dumps(summary, sort_keys=True))
    return 0
