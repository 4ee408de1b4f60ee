"""Checkpoints: everything a training run needs to continue exactly, written atomically.

A checkpoint holds the model (online and EMA target weights), the optimizer and grad-scaler state,
the step, every RNG state (python, numpy, torch CPU and CUDA), the window sampler's state, the
collapse detector's state, the TrainSpec and the resolved ModelConfig, and the dataset's metadata
(task, action_dim, image_size, obs_mode, state_dim, ...), which planners check their env against,
and `compute`: what the run cost up to it (wall_s, cpu_s, gpu_s, flops_per_step, flops_total; see
`hjepa_core.training.trainer`; absent from checkpoints written before compute was recorded).
Stopping at step n and resuming reproduces, on CPU, the weights an uninterrupted run has at any later
step. Files are written to a temp name and renamed, so a reader never sees half a checkpoint.
"""

from __future__ import annotations

import os
import random
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hjepa_core.configs.model import AblationConfig, ModelConfig
from hjepa_core.models.hjepa import HJEPA

FORMAT = "hjepa-checkpoint/1"
FINAL_NAME = "final.pt"


def periodic_name(step: int) -> str:
    return f"ckpt-{step:07d}.pt"


def save_checkpoint(path: Path, payload: dict[str, Any]) -> Path:
    """torch.save to a unique temp file beside `path`, then rename over it."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        torch.save({"format": FORMAT, **payload}, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The payload of a checkpoint file (tensors on CPU). Only plain data is unpickled."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: {path} does not exist")
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if payload.get("format") != FORMAT:
        raise ValueError(f"checkpoint: {path} is not an {FORMAT} file (format={payload.get('format')!r})")
    return payload


def rng_state() -> dict[str, Any]:
    """Every global RNG the training loop can draw from (numpy's as plain lists, for weights_only loads)."""
    np_state = np.random.get_state(legacy=False)
    state = {
        "python": random.getstate(),
        "numpy": {**np_state, "state": {k: np.asarray(v).tolist() for k, v in np_state["state"].items()}},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(_as_tuples(state["python"]))
    np_state = state["numpy"]
    key = np_state["state"]
    np.random.set_state(
        {**np_state, "state": {"key": np.asarray(key["key"], dtype=np.uint32), "pos": int(key["pos"])}}
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _as_tuples(value: Any) -> Any:
    """python's random state is nested tuples; a round trip may hand back lists."""
    return tuple(_as_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value


PROPOSAL_PREFIX = "action_proposal."


def model_from_payload(payload: dict[str, Any]) -> HJEPA:
    """Rebuild the HJEPA a checkpoint describes and load its weights (online and EMA)."""
    # a checkpoint written before level 2 had macro-actions holds a model without them
    config = ModelConfig.model_validate({"macro_action_dim": 0, **payload["model_config"]})
    ablations = AblationConfig.model_validate(payload["spec"]["ablations"])
    model = HJEPA(config, ablations)
    if any(name.startswith(PROPOSAL_PREFIX) for name in payload["model"]):  # fitted after training
        model.attach_proposal()
    model.load_state_dict(payload["model"])
    model.metadata = dict(payload["dataset"], step=payload["step"], collapsed=payload["collapsed"])
    model.task = model.metadata.get("task")
    model.tasks = tuple(model.metadata.get("tasks") or ([model.task] if model.task else []))
    return model


def load_model(checkpoint: Path, device: str | torch.device = "cpu") -> HJEPA:
    """The trained world model of a checkpoint, in eval mode on `device`.

    `model.config` / `model.ablations` are its configs; `model.metadata` is a dict of the training
    dataset's metadata (task, action_dim, image_size, obs_mode, state_dim, episode_steps,
    dataset_hash) plus the checkpoint's `step` and whether the run `collapsed`; `model.task` is the task.
    """
    return model_from_payload(read_checkpoint(checkpoint)).to(device).eval()
