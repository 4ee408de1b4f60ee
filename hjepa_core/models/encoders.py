"""f¹: the observation encoder (paper Eq. 4, §IV-B) and f^(ℓ), the lifts between levels (Eq. 5, 17, 18).

f¹ takes a k-stack of observations — frames (uint8 [B, k, H, W, 3]) or low-dimensional states
([B, k, S]) — plus the k proprio vectors ([B, k, 7]) and returns z¹ [B, D1]. Frames are centred and
scaled (collapse on near-uniform tabletop images starts with raw pixels), stacked along channels, and
encoded by a conv or a ViT-style patch backbone; proprio is standardised with the training data's
per-dimension mean and std (buffers set by the trainer, saved with the weights: raw proprio is in
metres and m/s, an order of magnitude below the pixel inputs, and it carries the velocity the
actions change; `ModelConfig.proprio_velocity` says whether f¹ sees that velocity), projected by a
small MLP and fused with the visual features (§IV-B). Every latent ends in a LayerNorm without affine
parameters, so online
latents, targets and predictions all live in the same layer-normalised space.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hjepa_core.configs.model import PROPRIO_VELOCITY, ModelConfig

PIXEL_MEAN = 0.5  # frames are mapped from [0, 255] to (x/255 - PIXEL_MEAN) / PIXEL_SCALE
PIXEL_SCALE = 0.25
MIN_INPUT_STD = 1e-2  # floor of the per-dimension std used to standardise proprio / state inputs
CONV_KERNEL = 4  # each conv stage halves the resolution: kernel 4, stride 2, padding 1
PROPRIO_VELOCITY_INDICES = range(PROPRIO_VELOCITY.start, PROPRIO_VELOCITY.stop)
GROUPS_PER_NORM = 8  # GroupNorm groups in conv stages (fewer when the channels do not divide)


def latent_norm(dim: int) -> nn.LayerNorm:
    """The normalisation every latent ends in (layer-normalised targets)."""
    return nn.LayerNorm(dim, elementwise_affine=False)


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.GELU(), nn.Linear(hidden, out_dim))


def normalise_pixels(pixels: Tensor) -> Tensor:
    """uint8 frames [..., T, H, W, 3] -> float [..., T, 3, H, W], centred and scaled."""
    x = pixels.movedim(-1, -3).to(torch.float32, memory_format=torch.contiguous_format)
    return x.mul_(1.0 / (255.0 * PIXEL_SCALE)).sub_(PIXEL_MEAN / PIXEL_SCALE)


class ConvBackbone(nn.Module):
    """Stride-2 conv stages, then the flattened feature map projected to `encoder_dim`.
    Flattening (not pooling) keeps where things are, which is what control needs."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = 3 * cfg.frame_stack
        for out in cfg.conv_channels:
            groups = GROUPS_PER_NORM if out % GROUPS_PER_NORM == 0 else 1
            layers += [nn.Conv2d(channels, out, CONV_KERNEL, stride=2, padding=1), nn.GroupNorm(groups, out), nn.GELU()]
            channels = out
        self.stages = nn.Sequential(*layers)
        side = cfg.image_size // 2 ** len(cfg.conv_channels)
        self.project = nn.Linear(channels * side * side, cfg.encoder_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.project(self.stages(x).flatten(1))


class ViTBackbone(nn.Module):
    """A compact ViT (the paper truncates a ViT-B/16 to six layers): patch tokens plus a proprio
    token through pre-norm transformer blocks, mean-pooled. Proprio is fused as a token here."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.encoder_dim
        self.patchify = nn.Conv2d(3 * cfg.frame_stack, d, cfg.patch_size, stride=cfg.patch_size)
        patches = (cfg.image_size // cfg.patch_size) ** 2
        self.position = nn.Parameter(torch.randn(1, patches + 1, d) * 0.02)
        hidden = int(d * cfg.mlp_ratio)
        block = nn.TransformerEncoderLayer(
            d, cfg.encoder_heads, hidden, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.blocks = nn.TransformerEncoder(block, cfg.encoder_depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)

    def forward(self, x: Tensor, proprio_token: Tensor) -> Tensor:
        tokens = self.patchify(x).flatten(2).transpose(1, 2)
        tokens = torch.cat([tokens, proprio_token[:, None]], dim=1) + self.position
        return self.norm(self.blocks(tokens)).mean(dim=1)


class ObservationEncoder(nn.Module):
    """f¹ (Eq. 4): k-stack of observations + proprio -> z¹ [B, D1].

    `forward(obs)` takes raw observations; it is `prepare` (per-frame input processing, any number
    of frames) followed by `encode_prepared` (k-stacks of prepared frames)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d, latent = cfg.encoder_dim, cfg.latent_dims[0]
        self.obs_mode = cfg.obs_mode
        self.backbone_kind = cfg.backbone if cfg.obs_mode == "pixels" else "state"
        # Which proprio (and state) entries f¹ sees: all, or all but the end-effector velocity
        # (ModelConfig.proprio_velocity). The env's state vector starts with its proprio, so the same
        # indices hold the velocity there.
        kept = self._kept(cfg.proprio_dim, cfg.proprio_velocity)
        self.register_buffer("proprio_index", torch.tensor(kept, dtype=torch.long), persistent=False)
        self.proprio = mlp(cfg.frame_stack * len(kept), d, d)
        if self.backbone_kind == "conv":
            self.backbone = ConvBackbone(cfg)
        elif self.backbone_kind == "vit":
            self.backbone = ViTBackbone(cfg)
        else:
            if cfg.state_dim is None:
                raise ValueError("state_dim: a state-mode encoder needs the state size")
            state_kept = self._kept(cfg.state_dim, cfg.proprio_velocity)
            self.register_buffer("state_index", torch.tensor(state_kept, dtype=torch.long), persistent=False)
            self.backbone = mlp(cfg.frame_stack * len(state_kept), d, d)
        # vit fuses proprio as a token inside the backbone; conv and state fuse here
        fused = d if self.backbone_kind == "vit" else 2 * d
        self.head = nn.Sequential(mlp(fused, d, latent), latent_norm(latent))
        # input standardisation (identity until `set_input_statistics`)
        self.register_buffer("proprio_mean", torch.zeros(cfg.proprio_dim))
        self.register_buffer("proprio_std", torch.ones(cfg.proprio_dim))
        state_dim = cfg.state_dim if cfg.obs_mode == "state" else 0  # empty buffers in pixels mode
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))

    @staticmethod
    def _kept(dim: int, velocity: bool) -> list[int]:
        return [i for i in range(dim) if velocity or i not in PROPRIO_VELOCITY_INDICES]

    @torch.no_grad()
    def set_input_statistics(self, stats: dict[str, tuple[Tensor, Tensor]]) -> None:
        """Standardise `proprio` (and `state`) inputs with these per-dimension (mean, std)."""
        for key, (mean, std) in stats.items():
            getattr(self, f"{key}_mean").copy_(mean)
            getattr(self, f"{key}_std").copy_(std.clamp_min(MIN_INPUT_STD))

    def prepare(self, obs: dict[str, Tensor]) -> dict[str, Tensor]:
        """Per-frame input processing: pixels uint8 [..., H, W, 3] -> normalised float [..., 3, H, W];
        proprio and state standardised."""
        proprio = ((obs["proprio"].float() - self.proprio_mean) / self.proprio_std).index_select(-1, self.proprio_index)
        if self.obs_mode == "pixels":
            return {"pixels": normalise_pixels(obs["pixels"]), "proprio": proprio}
        state = ((obs["state"].float() - self.state_mean) / self.state_std).index_select(-1, self.state_index)
        return {"state": state, "proprio": proprio}

    def encode_prepared(self, obs: dict[str, Tensor]) -> Tensor:
        """k-stacks of prepared observations ([B, k, 3, H, W] or [B, k, S], proprio [B, k, P]) -> [B, D1]."""
        proprio = self.proprio(obs["proprio"].flatten(1))
        if self.backbone_kind == "state":
            features = torch.cat([self.backbone(obs["state"].flatten(1)), proprio], dim=1)
        else:
            frames = obs["pixels"].flatten(1, 2)  # frames stacked along channels: [B, 3k, H, W]
            if self.backbone_kind == "vit":
                features = self.backbone(frames, proprio)
            else:
                features = torch.cat([self.backbone(frames), proprio], dim=1)
        return self.head(features)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        return self.encode_prepared(self.prepare(obs))


class LatentLift(nn.Module):
    """f^(ℓ) (Eq. 5, 17, 18): level ℓ-1 latent [..., D_{ℓ-1}] -> level ℓ latent [..., D_ℓ]."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(mlp(in_dim, hidden, out_dim), latent_norm(out_dim))

    def forward(self, z: Tensor) -> Tensor:
        return self.net(z)
