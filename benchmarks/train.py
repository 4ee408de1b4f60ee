"""Training throughput: the project's training step against a bare PyTorch loop over the same model.

Collects a small Push dataset with the project's collector into a temp dir (`--obs-mode pixels`, the
default: 64x64 frames, Table VII; `--obs-mode state`: the low-dimensional state of the CPU recipe),
then, in the same run and interleaved so that both share the machine's load:

- `samples_per_s`: `Trainer.step()` — window sampling from the stored dataset (opened with
  `open_dataset`), host-to-device copy, Eq. 12, AdamW, EMA, and the metrics/collapse check every
  `log_every` steps — at the CPU default preset and Table VII's batch of 128 on pixels, the CPU
  recipe's batch of 64 on states (`TrainConfig`'s default);
- `bare_samples_per_s`: the bound, a plain loop over an identical model on one pre-made in-memory
  batch: the same loss, backward, gradient clipping, AdamW step and EMA update (the trainer's own
  optimizer and Eq. 8 functions), nothing else;
- `ratio` = samples_per_s / bare_samples_per_s (target >= 0.9 on pixels, >= 0.8 on states);
- `frame_stack`: 1 is the per-frame latent (the default), 4 the paper's stacked encoder with velocity
  (`--frame-stack 4`); a window of k+R frames encodes k-stacks at each position, so k = 4 moves and
  convolves four times the pixels per encoded position;
- `gflops_per_s`: FLOPs of one training step (forward + backward, counted by
  torch.utils.flop_counter.FlopCounterMode) times steps per second of the project's loop.

Means over `--steps` steps of each loop, timed in alternation (project step, bare step, ...) so that
both see the same machine load; with the default 20 steps and `log_every` 10 the project's loop
includes its logging steps at their real frequency. `--threads` sets torch's intra-op threads.
Collection renders headless: run with `MUJOCO_GL=egl`, as every collecting command.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from hjepa_core.configs.data import CollectSpec
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.model import DEFAULT_PRESET, ModelConfig
from hjepa_core.configs.train import CPU_RECIPE_BATCH_SIZE, TrainConfig, TrainSpec
from hjepa_core.data import collect, open_dataset
from hjepa_core.models import HJEPA, count_parameters
from hjepa_core.training import Trainer, compute_losses, ema_update
from hjepa_core.training.optimizer import build_optimizer, clip_gradients

WARMUP_STEPS = 2
PIXELS_BATCH_SIZE = 128  # Table VII


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default=DEFAULT_PRESET, help="model preset (default: the CPU default)")
    parser.add_argument("--obs-mode", default="pixels", choices=["pixels", "state"],
                        help="observations: 64x64 frames (default) or the CPU recipe's low-dimensional state")
    parser.add_argument("--batch-size", type=int, default=None,
                        help=f"default: Table VII's {PIXELS_BATCH_SIZE} on pixels, the CPU recipe's "
                             f"{CPU_RECIPE_BATCH_SIZE} on states")
    parser.add_argument("--image-size", type=int, default=64, help="Table VII: 64 (pixels only)")
    parser.add_argument("--trajectories", type=int, default=16, help="trajectories collected for the dataset")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per loop (>= log_every, to include logging)")
    parser.add_argument("--frame-stack", type=int, default=ModelConfig.model_fields["frame_stack"].default,
                        help="frames per observation (default: the per-frame latent's 1; the paper's stack: 4)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])


class BareLoop:
    """The same model and loss as the project's step, driven by plain PyTorch on a fixed batch."""

    def __init__(self, spec: TrainSpec, model_config: ModelConfig, batch: dict[str, torch.Tensor], device) -> None:
        torch.manual_seed(spec.seed)
        self.cfg = spec.train
        self.model = HJEPA(model_config, spec.ablations).to(device)
        self.params = self.model.online_parameters()
        self.optimizer = build_optimizer(self.params, self.cfg)
        self.batch = {k: v.to(device) for k, v in batch.items()}
        cuda = torch.device(device).type == "cuda"
        dtype = torch.bfloat16 if cuda and torch.cuda.is_bf16_supported() else torch.float16
        amp = cuda and self.cfg.amp
        self.autocast = (lambda: torch.autocast("cuda", dtype=dtype)) if amp else contextlib.nullcontext
        self.scaler = torch.amp.GradScaler("cuda", enabled=amp and dtype == torch.float16)

    def step(self) -> None:
        with self.autocast():
            loss = compute_losses(self.model, self.batch, self.cfg).loss
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.unscale_(self.optimizer)
        clip_gradients(self.params, self.cfg.grad_clip_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        for target, online in self.model.ema_pairs():
            ema_update(target, online, self.cfg.ema_momentum)


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, device: torch.device) -> float:
    synchronize(device)
    start = time.perf_counter()
    fn()
    synchronize(device)
    return time.perf_counter() - start


def step_flops(loop: BareLoop) -> int:
    """FLOPs of one training step's forward and backward (the optimizer's are negligible)."""
    counter = FlopCounterMode(display=False)
    with counter:
        with loop.autocast():
            loss = compute_losses(loop.model, loop.batch, loop.cfg).loss
        loss.backward()
    loop.optimizer.zero_grad(set_to_none=True)
    return counter.get_total_flops()


def run(args: argparse.Namespace) -> dict:
    if args.threads:
        torch.set_num_threads(args.threads)
    pixels = args.obs_mode == "pixels"
    batch = args.batch_size or (PIXELS_BATCH_SIZE if pixels else CPU_RECIPE_BATCH_SIZE)
    with tempfile.TemporaryDirectory(prefix="hjepa-bench-train-") as tmp:
        start = time.perf_counter()
        env = EnvConfig(task="push", image_size=args.image_size, obs_mode=args.obs_mode)
        collect(CollectSpec(env=env, trajectories=args.trajectories, shard_size=args.trajectories), Path(tmp))
        collect_s = time.perf_counter() - start
        dataset = open_dataset(Path(tmp))

        shapes = {"obs_mode": "pixels", "image_size": args.image_size} if pixels else {"obs_mode": "state"}  # state_dim: the dataset's
        spec = TrainSpec(
            model=ModelConfig(preset=args.preset, frame_stack=args.frame_stack,
                              proprio_velocity=args.frame_stack > 1, **shapes),
            train=TrainConfig(batch_size=batch, device=args.device, steps=10**6),
        )
        trainer = Trainer(spec, dataset)
        bare = BareLoop(spec, trainer.model_config, trainer.sampler.sample(), trainer.device)
        device = trainer.device
        flops = step_flops(bare)
        for _ in range(WARMUP_STEPS):
            trainer.step()
            bare.step()
        project_s, bare_s = [], []
        for _ in range(args.steps):  # alternate single steps, so both loops see the same machine load
            project_s.append(timed(trainer.step, device))
            bare_s.append(timed(bare.step, device))
    project, plain = statistics.fmean(project_s), statistics.fmean(bare_s)
    return {
        "samples_per_s": batch / project,
        "bare_samples_per_s": batch / plain,
        "ratio": plain / project,
        "gflops_per_s": flops / project / 1e9,
        "bare_gflops_per_s": flops / plain / 1e9,
        "gflop_per_step": flops / 1e9,
        "step_ms": project * 1e3,
        "bare_step_ms": plain * 1e3,
        "preset": args.preset,
        "params": count_parameters(trainer.model),
        "batch_size": batch,
        "obs_mode": args.obs_mode,
        "image_size": args.image_size if pixels else None,
        "frame_stack": args.frame_stack,
        "log_every": spec.train.log_every,
        "threads": torch.get_num_threads(),
        "device": str(device),
        "collect_s": collect_s,
        "dataset_trajectories": args.trajectories,
    }
