"""The model size table: the paper's Table III variants and CPU-scale presets of the same structure.

Plain data (no torch), so validating a `ModelConfig` against it stays cheap: the API validates
every submitted spec and never builds a network.

Paper presets use the ViT backbone of §VII-F (encoder depth 6, predictor depth 4, latents 512/256 as
in Table VII) and differ in width; each one's parameter count P (counted from the built module, see
`hjepa_core.models.params`) is within ±15 % of Table III as the paper builds it, without level 2's latent
macro-actions (`model.macro_action_dim: 0`); the default macro-action predictor adds a predictor's worth. Table III's K = 4 and K = 8 variants differ
only in the stride, which changes no parameter, so both share one architecture (P ≈ 35 M lies within
15 % of both 32 M and 36 M).

CPU presets (nano < micro < mini, about 0.1 M to 2 M) keep the structure — two levels, K = 4,
action-conditioned g¹ with sub-goal and horizon tokens, goal-conditioned g² — with the cheap conv
backbone, so a scaling sweep runs on a CPU in minutes. `micro` is the CPU default preset
(`hjepa_core.configs.model.DEFAULT_PRESET`): small enough that 3 CEM iterations of 64 candidates over
8 steps fit the planning benchmark's 20 ms per action on one CPU core; `mini` is about 4x slower.

Every preset lists three latent sizes (levels 1-3); a config with fewer levels uses the first ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal


@dataclass(frozen=True)
class Preset:
    name: str
    scale: Literal["paper", "cpu"]
    sizes: dict[str, Any] = field(repr=False)
    paper_params_m: float | None = None  # Table III's count (millions) this preset reproduces
    description: str = ""


PAPER_TOLERANCE = 0.15  # presets must lie within ±15 % of Table III's count

# conv_channels are unused by the vit backbone but every preset lists every size field
_VIT = dict(backbone="vit", patch_size=8, encoder_depth=6, predictor_depth=4, mlp_ratio=4.0, conv_channels=(32, 64))
_CONV = dict(encoder_depth=0, encoder_heads=1, patch_size=8, mlp_ratio=2.0, backbone="conv")


def _cpu(name: str, latent_dims: tuple[int, int, int], conv_channels: tuple[int, ...], predictor: tuple[int, int, int],
         latent_tokens: int, description: str) -> Preset:
    """A CPU preset: two levels, K = 4, the conv backbone as wide as level 1's latent; `predictor` is (width,
    depth, heads)."""
    predictor_dim, predictor_depth, predictor_heads = predictor
    sizes = dict(_CONV, levels=2, stride=4, latent_dims=latent_dims, encoder_dim=latent_dims[0],
                 conv_channels=conv_channels, predictor_dim=predictor_dim, predictor_depth=predictor_depth,
                 predictor_heads=predictor_heads, latent_tokens=latent_tokens)
    return Preset(name, "cpu", sizes, description=description)


def _paper(name: str, levels: int, stride: int, encoder: tuple[int, int], predictor: tuple[int, int],
           params_m: float, description: str) -> Preset:
    """A Table III variant: the §VII-F ViT with Table VII's latents; `encoder` and `predictor` are (width, heads)."""
    (encoder_dim, encoder_heads), (predictor_dim, predictor_heads) = encoder, predictor
    sizes = dict(_VIT, levels=levels, stride=stride, latent_dims=(512, 256, 128), encoder_dim=encoder_dim,
                 encoder_heads=encoder_heads, predictor_dim=predictor_dim, predictor_heads=predictor_heads,
                 latent_tokens=4)
    return Preset(name, "paper", sizes, paper_params_m=params_m, description=description)


_TABLE = [
    _cpu("nano", (32, 16, 16), (8, 16, 16), (32, 1, 2), 1, "smallest CPU preset (about 0.1 M): tests and quick sweeps"),
    _cpu("micro", (64, 32, 32), (16, 32, 32), (64, 2, 4), 1, "CPU default preset (planning benchmark, demo)"),
    _cpu("mini", (128, 64, 64), (32, 64, 64), (128, 2, 4), 2, "largest CPU preset (about 2 M)"),
    _paper("tiny", 1, 4, (256, 4), (256, 4), 12, "Table III Tiny (1 level)"),
    _paper("small", 1, 4, (416, 8), (416, 8), 28, "Table III Small (1 level)"),
    _paper("base", 1, 4, (640, 8), (576, 8), 60, "Table III Base (1 level)"),
    _paper("hier_k4", 2, 4, (320, 8), (384, 6), 32, "Table III Hierarchical K = 4 (2 levels)"),
    _paper("hier_k8", 2, 8, (320, 8), (384, 6), 36, "Table III Hierarchical K = 8 (2 levels)"),
]

PRESETS: dict[str, Preset] = {p.name: p for p in _TABLE}
CPU_PRESETS = tuple(p.name for p in _TABLE if p.scale == "cpu")
PAPER_PRESETS = tuple(p.name for p in _TABLE if p.scale == "paper")
