"""Training throughput: the project's training step against a bare PyTorch loop over the same model.

Collects a small Push dataset with the project's collector into a temp dir (64x64 frames, Table VII),
then, in the same run and interleaved so that both share the machine's load:

- `samples_per_s`: `Trainer.step()` — window sampling from the stored dataset (opened with
  `open_dataset`), host-to-device copy, Eq. 12, AdamW, EMA, and the metrics/collapse check every
  `log_every` steps — at the CPU default preset and Table VII's batch of 128;
- `bare_samples_per_s`: a plain loop over an identical model on one in-memory batch: the same loss,
  backward, AdamW step and EMA lerp, nothing else;
- `ratio` = samples_per_s / bare_samples_per_s (target >= 0.9);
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
from hjepa_core.configs.train import TrainConfig, TrainSpec
from hjepa_core.data import collect, open_dataset
from hjepa_core.models import HJEPA, count_parameters
from hjepa_core.training import Trainer, compute_losses

WARMUP_STEPS = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default=DEFAULT_PRESET, help="model preset (default: the CPU default)")
    parser.add_argument("--batch-size", type=int, default=128, help="Table VII: 128")
    parser.add_argument("--image-size", type=int, default=64, help="Table VII: 64")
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
        self.optimizer = torch.optim.AdamW(self.params, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)
        self.batch = {k: v.to(device) for k, v in batch.items()}
        self.pairs = [(list(t.parameters()), list(o.parameters())) for t, o in self.model.ema_pairs()]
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
        torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        with torch.no_grad():
            for target, online in self.pairs:
                for t, o in zip(target, online):
                    t.lerp_(o, 1.0 - self.cfg.ema_momentum)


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
    with tempfile.TemporaryDirectory(prefix="hjepa-bench-train-") as tmp:
        start = time.perf_counter()
        env = EnvConfig(task="push", image_size=args.image_size)
        collect(CollectSpec(env=env, trajectories=args.trajectories, shard_size=args.trajectories), Path(tmp))
        collect_s = time.perf_counter() - start
        dataset = open_dataset(Path(tmp))

        spec = TrainSpec(
            model=ModelConfig(preset=args.preset, image_size=args.image_size, frame_stack=args.frame_stack,
                              proprio_velocity=args.frame_stack > 1),
            train=TrainConfig(batch_size=args.batch_size, device=args.device, steps=10**6),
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
    batch = args.batch_size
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
        "image_size": args.image_size,
        "frame_stack": args.frame_stack,
        "log_every": spec.train.log_every,
        "threads": torch.get_num_threads(),
        "device": str(device),
        "collect_s": collect_s,
        "dataset_trajectories": args.trajectories,
    }
