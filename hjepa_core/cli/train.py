"""`hjepa train`: train an H-JEPA locally on a stored dataset, with a progress bar.

    hjepa train --dataset DIR --out DIR                       # the CPU recipe: micro, 3,000 steps
    hjepa train --dataset DIR --out DIR --preset nano --steps 300
    hjepa train --dataset DIR --out DIR --config spec.yaml    # a TrainSpec as YAML/JSON; flags override it

The model's input shapes (obs_mode, image_size, action_dim, proprio_dim, state_dim) are taken from the
dataset unless the config sets them; a config that contradicts the dataset fails before training,
naming the field. Checkpoints go to OUT/ckpt-STEP.pt and OUT/final.pt; metrics are appended to
OUT/metrics.jsonl. The last line printed is a JSON object with the final checkpoint and metrics.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from hjepa_core.cli.flags import field_help
from hjepa_core.configs.model import AblationConfig, ModelConfig
from hjepa_core.configs.train import TrainConfig, TrainSpec
from hjepa_core.data import read_manifest

# flag -> (section of the TrainSpec, field, type)
FLAGS: dict[str, tuple[str | None, str, type]] = {
    "preset": ("model", "preset", str),
    "levels": ("model", "levels", int),
    "stride": ("model", "stride", int),
    "goal_fusion": ("model", "goal_fusion", str),
    "backbone": ("model", "backbone", str),
    "steps": ("train", "steps", int),
    "batch_size": ("train", "batch_size", int),
    "lr": ("train", "lr", float),
    "rollout_horizon": ("train", "rollout_horizon", int),
    "log_every": ("train", "log_every", int),
    "checkpoint_every": ("train", "checkpoint_every", int),
    "device": ("train", "device", str),
    "fraction": (None, "data_fraction", float),
    "seed": (None, "seed", int),
}
ABLATIONS = ("no_level2", "no_goal_token", "no_var_reg", "shared_predictor", "no_horizon_embedding")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True, help="a finished dataset directory (hjepa collect)")
    parser.add_argument("--out", type=Path, required=True, help="directory for checkpoints and metrics.jsonl")
    parser.add_argument("--config", type=Path, help="a TrainSpec as YAML or JSON; flags override its fields")
    sections = {"model": ModelConfig, "train": TrainConfig, None: TrainSpec}
    for flag, (section, field, kind) in FLAGS.items():
        where = f"{section}.{field}" if section else field
        parser.add_argument(f"--{flag.replace('_', '-')}", dest=flag, type=kind, default=None,
                            help=field_help(sections[section], field, where))
    for name in ABLATIONS:
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, action="store_true",
                            help=field_help(AblationConfig, name, f"ablations.{name}"))
    parser.add_argument("--resume", type=Path, help="continue from this checkpoint (same spec and dataset)")
    parser.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's choice)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def dataset_shapes(dataset: Path) -> dict[str, Any]:
    """The model fields a dataset determines."""
    manifest = read_manifest(dataset)
    pixels = "pixels" in manifest.obs_keys
    shapes: dict[str, Any] = {
        "obs_mode": "pixels" if pixels else "state",
        "action_dim": manifest.action_dim,
        "proprio_dim": manifest.arrays["proprio"].shape[-1],
    }
    if pixels:
        shapes["image_size"] = manifest.image_size
    else:
        shapes["state_dim"] = manifest.arrays["state"].shape[-1]
    return shapes


def spec_from_args(args: argparse.Namespace) -> TrainSpec:
    raw: dict[str, Any] = (yaml.safe_load(args.config.read_text()) or {}) if args.config else {}
    if not isinstance(raw, dict):
        raise ValueError(f"--config: {args.config} must hold a mapping (a TrainSpec)")
    for flag, (section, field, _) in FLAGS.items():
        value = getattr(args, flag)
        if value is not None:
            (raw.setdefault(section, {}) if section else raw)[field] = value
    for name in ABLATIONS:
        if getattr(args, name):
            raw.setdefault("ablations", {})[name] = True
    model = raw.setdefault("model", {})
    for field, value in dataset_shapes(args.dataset).items():
        model.setdefault(field, value)
    return TrainSpec.model_validate(raw)


def run(args: argparse.Namespace) -> int:
    try:
        spec = spec_from_args(args)
    except (ValueError, ValidationError, OSError, yaml.YAMLError) as err:
        print(f"hjepa train: invalid training spec: {err}", file=sys.stderr)
        return 2
    import torch  # after argument checks: torch takes seconds to import

    from hjepa_core.logging import JsonlLogger
    from hjepa_core.training import read_checkpoint, train

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        checkpoint = train(
            spec,
            args.dataset,
            args.out,
            resume_from=args.resume,
            logger=JsonlLogger(args.out / "metrics.jsonl"),
            progress=not args.quiet,
        )
    except ValueError as err:  # a model/dataset mismatch, or a resume from another spec
        print(f"hjepa train: {err}", file=sys.stderr)
        return 2
    payload = read_checkpoint(checkpoint)
    result = {"checkpoint": str(checkpoint), "step": payload["step"], "collapsed": payload["collapsed"]}
    result["metrics"] = payload["metrics"]
    print(json.dumps(result))
    return 0
