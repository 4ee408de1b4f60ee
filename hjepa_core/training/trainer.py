"""The train stage: `train(spec, dataset, out) -> checkpoint` (a stage function:
it knows nothing of Ray, SQL or MLflow; `workers.tasks` wraps it).

Pure in its inputs: the same spec, dataset and seed give the same weights on CPU, and a run stopped
at step n and resumed from its checkpoint reaches the weights of an uninterrupted one. Bad configs —
a frame size, action size, observation mode or state size that does not match the dataset — fail in
`check_dataset` before any training, naming the field.

Per step: draw a window batch (`hjepa_core.data.WindowSampler`), compute Eq. 12 (`objective`), one
AdamW step (mixed precision on CUDA), then the EMA update of the targets (Eq. 8). Every `log_every`
steps, from step 0, the losses and diagnostics go to the MetricLogger and the collapse detector. At
every checkpoint a cheap energy-landscape probe (`hjepa_core.evaluation.probe`, `probe_states` states
in the dataset's env) is logged by step too: whether the energy can plan, before any closed loop.

Compute (`hjepa_core.compute`): every checkpoint records under `compute` the run's wall
time, CPU-seconds and GPU-seconds so far (from `train()`'s start, dataset loading included, plus what
the checkpoint it resumed from had recorded) and its FLOPs: `flops_per_step` is counted once, on the
first step a process runs (or taken from the checkpoint it resumed from), with torch's FLOP counter
around that step's forward and backward pass of Eq. 12 (the online and EMA-target encoders, every
level's predictors, the rollouts, the inverse-dynamics head, the variance and covariance terms: their
matrix products and convolutions); the AdamW update, the EMA update (Eq. 8), sampling the batch, the
logged diagnostics and the probe are not counted. Every step has the same shapes (a fixed batch and
horizon), so `flops_total` is `flops_per_step` times the steps done.
"""

from __future__ import annotations

import contextlib
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from hjepa_core.compute import FLOPS_PER_STEP, FLOPS_TOTAL, Compute, ComputeMeter, count_flops
from hjepa_core.configs.evaluation import ProbeConfig
from hjepa_core.configs.model import ModelConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.configs.train import TrainSpec
from hjepa_core.data import TrajectoryDataset, WindowSampler, open_dataset
from hjepa_core.devices import resolve_device
from hjepa_core.evaluation.probe import probe_model
from hjepa_core.logging import MetricLogger, NullLogger
from hjepa_core.models.hjepa import HJEPA
from hjepa_core.training.checkpoint import (
    FINAL_NAME,
    periodic_name,
    read_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from hjepa_core.training.collapse import CollapseDetector
from hjepa_core.training.ema import ema_momentum, ema_update
from hjepa_core.training.metrics import dimension_std, rankme, sensitivity
from hjepa_core.training.optimizer import build_optimizer, clip_gradients, load_optimizer_state
from hjepa_core.training.proposal import fit_proposal
from hjepa_core.training.objective import BatchLosses, compute_losses

PIXELS, STATE, PROPRIO = "pixels", "state", "proprio"


# ---------------------------------------------------------------- set-up


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def dataset_metadata(dataset: TrajectoryDataset) -> dict[str, Any]:
    """What a checkpoint records about its training data (planners check their env against it)."""
    manifest = dataset.manifest
    spec = manifest.spec if manifest is not None else None
    tasks = list(spec.task_names) if spec is not None else []
    return {
        "task": tasks[0] if len(tasks) == 1 else None,  # a model of a mixed collection has no one task
        "tasks": tasks,
        "obs_mode": PIXELS if PIXELS in dataset.obs_keys else STATE,
        "image_size": dataset.image_size,
        "action_dim": dataset.action_dim,
        "proprio_dim": int(dataset.observations[PROPRIO].shape[-1]),
        "state_dim": int(dataset.observations[STATE].shape[-1]) if STATE in dataset.observations else None,
        "episode_steps": dataset.episode_steps,
        "trajectories": dataset.num_trajectories,
        "dataset_hash": manifest.dataset_hash if manifest is not None else None,
    }


def input_statistics(dataset: TrajectoryDataset) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """Per-dimension mean and std of the low-dimensional inputs (proprio, state) over the dataset."""
    stats = {}
    for key in (PROPRIO, STATE):
        if key in dataset.observations:
            values = torch.from_numpy(dataset.observations[key]).flatten(0, -2).double()
            stats[key] = (values.mean(0).float(), values.std(0).float())
    return stats


def check_dataset(model: ModelConfig, dataset: TrajectoryDataset) -> ModelConfig:
    """The model config that trains on `dataset`, or a ValueError naming the mismatched field.
    In state mode an unset `state_dim` is taken from the dataset."""
    meta = dataset_metadata(dataset)
    fields = ["obs_mode", "action_dim", "proprio_dim"]
    if model.obs_mode == PIXELS:
        fields.append("image_size")
    elif model.state_dim is not None:
        fields.append("state_dim")
    for field in fields:
        if getattr(model, field) != meta[field]:
            raise ValueError(
                f"model.{field}: the model expects {getattr(model, field)!r}, the dataset has {meta[field]!r}"
            )
    if model.obs_mode == STATE and model.state_dim is None:
        return model.model_copy(update={"state_dim": meta["state_dim"]})
    return model


# ---------------------------------------------------------------- the loop


class Trainer:
    """One training run in memory: model, optimizer, sampler, detector; `step()` advances it by one."""

    def __init__(self, spec: TrainSpec, dataset: TrajectoryDataset, logger: MetricLogger | None = None,
                 meter: ComputeMeter | None = None) -> None:
        self.meter = meter or ComputeMeter()  # this process's share of the run's compute
        self.compute_before = Compute()  # what the checkpoint it resumed from had recorded
        self.flops_per_step: int | None = None  # counted on the first step (module doc)
        self.spec = spec
        self.cfg = spec.train
        self.logger = logger or NullLogger()
        self.dataset = dataset
        self.dataset_info = dataset_metadata(dataset)
        self.env_config = dataset.manifest.spec.env if dataset.manifest is not None else None  # for the probe
        self.model_config = check_dataset(spec.model, dataset)
        self.device = resolve_device(self.cfg.device, "train.device")
        seed_everything(spec.seed)
        self.sampler = WindowSampler(
            dataset,
            frame_stack=self.model_config.frame_stack,
            horizon=spec.window_horizon(dataset.episode_steps),
            goal_min_offset=spec.goal_min_offset,
            seed=spec.seed,
            batch_size=self.cfg.batch_size,
        )
        self.model = HJEPA(self.model_config, spec.ablations)
        self.model.set_input_statistics(input_statistics(dataset))
        self.model.to(self.device)
        self.params = self.model.online_parameters()
        self.optimizer = build_optimizer(self.params, self.cfg)
        cuda = self.device.type == "cuda"
        self.amp_dtype = torch.bfloat16 if cuda and torch.cuda.is_bf16_supported() else torch.float16
        self.use_amp = cuda and self.cfg.amp
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp and self.amp_dtype == torch.float16)
        self.detector = CollapseDetector(self.cfg.collapse)
        self.step_count = 0  # optimizer steps done
        self.last_metrics: dict[str, float] = {}

    # -- one step

    def learning_rate(self, step: int) -> float:
        warmup = self.cfg.warmup_steps
        return self.cfg.lr * min(1.0, (step + 1) / warmup) if warmup else self.cfg.lr

    def next_batch(self) -> dict[str, torch.Tensor]:
        return {k: v.to(self.device, non_blocking=True) for k, v in self.sampler.sample().items()}

    def optimize(self, batch: dict[str, torch.Tensor]) -> BatchLosses:
        """Eq. 12 on `batch`, one AdamW step and the EMA update (Eq. 8) at the current step."""
        step = self.step_count
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate(step)
        if self.flops_per_step is None:
            losses, self.flops_per_step = count_flops(lambda: self.forward_backward(batch))
        else:
            losses = self.forward_backward(batch)
        if self.cfg.grad_clip_norm is not None:
            self.scaler.unscale_(self.optimizer)
            clip_gradients(self.params, self.cfg.grad_clip_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        momentum = ema_momentum(step, self.cfg.steps, self.cfg.ema_momentum, self.cfg.ema_momentum_end)
        for target, online in self.model.ema_pairs():
            ema_update(target, online, momentum)
        self.step_count += 1
        return losses

    def forward_backward(self, batch: dict[str, torch.Tensor]) -> BatchLosses:
        """Eq. 12 on `batch` and its gradients (what `flops_per_step` counts)."""
        autocast = torch.autocast("cuda", dtype=self.amp_dtype) if self.use_amp else contextlib.nullcontext()
        with autocast:
            losses = compute_losses(self.model, batch, self.cfg)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(losses.loss).backward()
        return losses

    def step(self) -> dict[str, float] | None:
        """Draw a batch and optimise; returns the logged metrics on logging steps, else None."""
        step = self.step_count
        losses = self.optimize(self.next_batch())
        if step % self.cfg.log_every:
            return None
        metrics = self.diagnostics(losses, step)
        self.logger.log_metrics(metrics, step)
        self.last_metrics = metrics
        return metrics

    def diagnostics(self, losses: BatchLosses, step: int) -> dict[str, float]:
        metrics = {name: float(value) for name, value in losses.terms.items()}
        stds, ranks = [], []
        for level, z in losses.latents.items():
            std_mean, std_min = dimension_std(z)
            rank = rankme(z)
            metrics.update({f"std_mean_l{level}": std_mean, f"std_min_l{level}": std_min, f"rankme_l{level}": rank})
            stds.append(std_mean)
            ranks.append(rank)
        for name, (predict, inputs) in losses.probes.items():
            metrics[f"{name}_sensitivity"] = sensitivity(predict, inputs)
        metrics["lr"] = self.learning_rate(step)
        metrics["ema_momentum"] = ema_momentum(step, self.cfg.steps, self.cfg.ema_momentum, self.cfg.ema_momentum_end)
        metrics["collapsed"] = float(self.detector.update(step, min(stds), min(ranks)))
        return metrics

    def fit_proposal(self) -> dict[str, float]:
        """Attach the action proposal and fit it on the final latents (`hjepa_core.training.proposal`),
        logged at the last step; {} for a model built without one, with 0 fit steps, or collapsed."""
        if not self.model_config.action_proposal or not self.cfg.proposal.steps or self.detector.collapsed:
            return {}
        self.model.attach_proposal()
        # a short training (a test, a quick sweep) gets a fit no longer than itself
        steps = min(self.cfg.proposal.steps, self.cfg.steps)
        figures = fit_proposal(self.model, self.dataset, self.cfg.proposal, self.spec.seed, steps)
        self.logger.log_metrics(figures, self.step_count)
        self.last_metrics.update(figures)
        return figures

    def probe(self) -> dict[str, float]:
        """The cheap energy-landscape probe of the current model (`TrainConfig.probe_states` states) for each
        learned planner it supports, logged at the current step; {} without states or a simulator to probe.
        Level 2's own figures (`probe_l2_*`) are the same for both kinds, so they are measured once, under
        the planner that plans with level 2 (their level-2 search is most of a probe's cost)."""
        if not self.cfg.probe_states or self.env_config is None:
            return {}
        probe_cfg = ProbeConfig(states=self.cfg.probe_states)
        figures = {}
        for kind in ("flat", "hierarchical")[: 2 if self.model.levels >= 2 else 1]:
            planner = PlannerConfig(kind=kind, device=self.device.type)
            level2 = kind == "hierarchical"
            for name, value in probe_model(self.model, planner, self.env_config, probe_cfg, level2).items():
                if name != "probe_states":
                    figures[f"{name}_{kind}"] = value
        self.logger.log_metrics(figures, self.step_count)
        self.last_metrics.update(figures)  # the checkpoint and the stage result carry the latest figures
        return figures

    # -- state

    def compute(self) -> dict[str, float | None]:
        """The run's compute so far (module doc): wall_s, cpu_s, gpu_s, flops_per_step, flops_total
        (the FLOPs are None before a step has been counted)."""
        used = self.compute_before + self.meter.read(gpus=1 if self.device.type == "cuda" else 0)
        per_step = self.flops_per_step
        return {**used.to_dict(), FLOPS_PER_STEP: per_step,
                FLOPS_TOTAL: None if per_step is None else per_step * self.step_count}

    def payload(self) -> dict[str, Any]:
        return {
            "spec": self.spec.model_dump(mode="json"),
            "model_config": self.model_config.model_dump(mode="json"),
            "dataset": self.dataset_info,
            "step": self.step_count,
            "collapsed": self.detector.collapsed,
            "metrics": self.last_metrics,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scaler": self.scaler.state_dict(),
            "sampler": self.sampler.state_dict(),
            "collapse": self.detector.state_dict(),
            "rng": rng_state(),
            "compute": self.compute(),
        }

    def resume(self, payload: dict[str, Any]) -> None:
        saved = TrainSpec.model_validate(payload["spec"])
        if saved.content_hash() != self.spec.content_hash():
            raise ValueError("resume_from: the checkpoint was trained with a different TrainSpec")
        if payload["dataset"]["dataset_hash"] != self.dataset_info["dataset_hash"]:
            raise ValueError("resume_from: the checkpoint was trained on a different dataset")
        self.model.load_state_dict(payload["model"])
        load_optimizer_state(self.optimizer, payload["optimizer"])
        self.scaler.load_state_dict(payload["scaler"])
        self.sampler.load_state_dict(payload["sampler"])
        self.detector.load_state_dict(payload["collapse"])
        set_rng_state(payload["rng"])
        self.step_count = int(payload["step"])
        self.last_metrics = dict(payload.get("metrics", {}))
        recorded = payload.get("compute") or {}  # absent from checkpoints written before it was recorded
        self.compute_before = Compute.from_dict(recorded)
        if recorded.get(FLOPS_PER_STEP) is not None:
            self.flops_per_step = int(recorded[FLOPS_PER_STEP])


# ---------------------------------------------------------------- the stage function


def train(
    spec: TrainSpec,
    dataset: Path,
    out: Path,
    resume_from: Path | None = None,
    logger: MetricLogger | None = None,
    progress: bool = False,
    stop_after: int | None = None,
) -> Path:
    """Train `spec` on the stored dataset at `dataset`; returns the final checkpoint's path.

    Writes `out/ckpt-STEP.pt` every `checkpoint_every` steps and `out/final.pt` at the end (also when
    the collapse detector stops the run early; the checkpoint then says `collapsed`). `stop_after=n`
    stops after n steps and returns `out/ckpt-n.pt` instead, from which `resume_from` continues.
    Each checkpoint's `compute` says what the run cost up to it (module doc).
    """
    meter = ComputeMeter()  # loading the dataset is part of the stage's cost
    trainer = Trainer(spec, open_dataset(Path(dataset), spec.data_fraction), logger, meter=meter)  # checks first
    if resume_from is not None:
        trainer.resume(read_checkpoint(resume_from))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    total = spec.train.steps if stop_after is None else min(stop_after, spec.train.steps)
    bar = tqdm(total=total, initial=trainer.step_count, disable=not progress, desc="train", dynamic_ncols=True)
    with bar:
        while trainer.step_count < total and not trainer.detector.should_stop:
            metrics = trainer.step()
            bar.update(1)
            if metrics is not None:
                bar.set_postfix(progress_fields(metrics), refresh=False)
            if trainer.step_count % spec.train.checkpoint_every == 0:
                trainer.probe()
                save_checkpoint(out / periodic_name(trainer.step_count), trainer.payload())
    if trainer.step_count < spec.train.steps and not trainer.detector.should_stop:
        return save_checkpoint(out / periodic_name(trainer.step_count), trainer.payload())
    fitted = trainer.fit_proposal()
    if trainer.step_count % spec.train.checkpoint_every or fitted:
        trainer.probe()  # the final model is probed too (again, once its proposal is fitted)
    return save_checkpoint(out / FINAL_NAME, trainer.payload())


def progress_fields(metrics: dict[str, float]) -> dict[str, str]:
    """The progress bar's postfix: losses and RankMe."""
    keys = ["loss", "pred_l1", "pred_l1_rollout", "pred_l2", "pred_l2_macro", "pred_l3", "var", "rankme_l1", "rankme_l2"]
    return {k: f"{metrics[k]:.3g}" for k in keys if k in metrics}
