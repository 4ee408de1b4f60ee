"""`hjepa models [--json] [--obs-mode pixels|state] [--image-size N]`: the model presets and their
parameter counts P.

P is counted from the instantiated modules (on the meta device): trainable online parameters, EMA
copies excluded (`hjepa_core.models.params`). P depends on the input: the encoder's first layers grow
with the image size, and state mode has no conv stack, so the header says which input was counted
(default: the default run's, `hjepa_core.configs.observation`; `--obs-mode pixels`, or an `--image-size`,
counts frames, 64x64 as in the paper unless the size is given). The last line is a JSON list with one
object per preset:
`name`, `levels`, `K` (None for one level), `params`, plus `scale`, `backbone`, `latent_dims` and
`paper_params` (Table III's count in parameters, for the paper presets).
"""

from __future__ import annotations

import argparse
import json
import sys

from pydantic import ValidationError

from hjepa_core.cli.flags import add_json_flag
from hjepa_core.cli.tables import render
from hjepa_core.configs.model import DEFAULT_PRESET, ModelConfig
from hjepa_core.configs.observation import DEFAULT_IMAGE_SIZE, DEFAULT_OBS_MODE
from hjepa_core.configs.presets import PRESETS
from hjepa_core.envs.tabletop import STATE_DIM
from hjepa_core.models import parameter_count


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_json_flag(parser)
    parser.add_argument("--obs-mode", choices=["pixels", "state"],
                        help=f"count P for this input (default: the default run's, {DEFAULT_OBS_MODE}; pixels "
                        "when --image-size is given)")
    parser.add_argument("--image-size", type=int,
                        help=f"pixels: the square frame side P is counted for (default: {DEFAULT_IMAGE_SIZE})")


def input_label(obs_mode: str, image_size: int) -> str:
    return f"{image_size}x{image_size} pixels" if obs_mode == "pixels" else f"{STATE_DIM}-d state"


def preset_rows(obs_mode: str = DEFAULT_OBS_MODE, image_size: int = DEFAULT_IMAGE_SIZE) -> list[dict]:
    rows = []
    shape = {"obs_mode": obs_mode, "image_size": image_size, **({"state_dim": STATE_DIM} if obs_mode == "state" else {})}
    for name, preset in PRESETS.items():
        cfg = ModelConfig(preset=name, **shape)
        rows.append(
            {
                "name": name,
                "levels": cfg.levels,
                "K": cfg.stride if cfg.levels >= 2 else None,
                "params": parameter_count(cfg),
                "scale": preset.scale,
                "backbone": cfg.backbone,
                "latent_dims": list(cfg.latent_dims),
                "paper_params": int(preset.paper_params_m * 1e6) if preset.paper_params_m else None,
                "default": name == DEFAULT_PRESET,
                "input": input_label(obs_mode, image_size),
            }
        )
    return rows


def input_of(args: argparse.Namespace) -> tuple[str, int]:
    """The observation mode and frame side the flags ask for: a frame side asks for pixels."""
    obs_mode = args.obs_mode or ("pixels" if args.image_size is not None else DEFAULT_OBS_MODE)
    return obs_mode, DEFAULT_IMAGE_SIZE if args.image_size is None else args.image_size


def run(args: argparse.Namespace) -> int:
    obs_mode, image_size = input_of(args)
    try:
        rows = preset_rows(obs_mode, image_size)
    except ValidationError as error:  # e.g. an image size the conv stages or patches do not divide
        reasons = sorted({e["msg"].removeprefix("Value error, ") for e in error.errors()})
        print(f"hjepa models: --image-size {image_size}: {'; '.join(reasons)}", file=sys.stderr)
        return 2
    if not args.json:
        print(f"P: trainable parameters at {input_label(obs_mode, image_size)} input")
        print(render(["preset", "scale", "levels", "K", "backbone", "params", "paper", ""],
                     ([r["name"], r["scale"], r["levels"], r["K"], r["backbone"], f"{r['params']:,}",
                       f"{r['paper_params'] / 1e6:.0f}M" if r["paper_params"] else None,
                       "(CPU default)" if r["default"] else ""] for r in rows),
                     right=["levels", "K", "params", "paper"]))
    print(json.dumps(rows))
    return 0
