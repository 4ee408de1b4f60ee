"""`hjepa models [--json]`: the model presets and their parameter counts P.

P is counted from the instantiated modules (on the meta device): trainable online parameters, EMA
copies excluded (`hjepa_core.models.params`). The last line is a JSON list with one object per preset:
`name`, `levels`, `K` (None for one level), `params`, plus `scale`, `backbone`, `latent_dims` and
`paper_params` (Table III's count in parameters, for the paper presets).
"""

from __future__ import annotations

import argparse
import json

from hjepa_core.configs.model import DEFAULT_PRESET, ModelConfig
from hjepa_core.configs.presets import PRESETS
from hjepa_core.models import parameter_count


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print only the JSON line")


def preset_rows() -> list[dict]:
    rows = []
    for name, preset in PRESETS.items():
        cfg = ModelConfig(preset=name)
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
            }
        )
    return rows


def run(args: argparse.Namespace) -> int:
    rows = preset_rows()
    if not args.json:
        print(f"{'preset':<9} {'scale':<6} {'levels':>6} {'K':>3} {'backbone':<8} {'params':>12} {'paper':>8}")
        for r in rows:
            paper = f"{r['paper_params'] / 1e6:.0f}M" if r["paper_params"] else "-"
            mark = "  (CPU default)" if r["default"] else ""
            print(f"{r['name']:<9} {r['scale']:<6} {r['levels']:>6} {r['K'] or '-':>3} {r['backbone']:<8} "
                  f"{r['params']:>12,} {paper:>8}{mark}")
    print(json.dumps(rows))
    return 0
