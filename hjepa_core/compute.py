"""Compute accounting of a stage: wall time, CPU-seconds and GPU-seconds, and the
training step's FLOPs. The stage measures what it knows; the worker and the service store it.

    meter = ComputeMeter()                        # started: a clock and the process's CPU time
    ...the stage's work...
    usage = meter.read(gpus=1 if device.type == "cuda" else 0)
    usage.to_dict()                               # {"wall_s": ..., "cpu_s": ..., "gpu_s": ...}

What is measured, and what not:
- `wall_s`: seconds of `time.perf_counter` from the meter's start to the read;
- `cpu_s`: CPU time (user + system) of this process over that span, all its threads (torch's
  intra-op pool, MuJoCo rendering, a logger's sender thread) from `time.process_time`, plus the CPU
  time of child processes that ended and were waited for meanwhile (`resource.getrusage`,
  RUSAGE_CHILDREN; the stages spawn none today). Threads that are not the stage's but share its
  process (a Ray worker's own) are counted too; on a dedicated worker process they cost little;
- `gpu_s`: `wall_s` times the CUDA devices the stage ran on (one for a CUDA training or a CUDA
  evaluation of a learned planner), 0 on CPU. Busy time of the GPU is not sampled: GPU-seconds
  are what the stage held, as a cluster bills them.

`Compute` values add up (`+`): a training resumed from a checkpoint adds its attempt to what the
checkpoint recorded; a collection adds its shards and its finalize. Work that a crashed attempt did
after its last checkpoint is not counted (it left no record), and neither is the output of a retry
that found the work done (it returns the first attempt's record).

`count_flops(fn)` runs `fn` once under `torch.utils.flop_counter.FlopCounterMode` and returns its
result and the floating-point operations the counter saw: matrix products (mm, addmm, bmm,
baddbmm, matmul), convolutions and attention, forward and backward, at 2 FLOPs per multiply-add.
Element-wise work (activations, norms, losses, the optimizer's update, the EMA) is not counted,
which is how the scaling-law literature counts training compute (Chinchilla's C ~ 6 N D).
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

T = TypeVar("T")
FIELDS = ("wall_s", "cpu_s", "gpu_s")  # a stage's measured compute, as it reports it
FLOPS_PER_STEP = "flops_per_step"  # a training's FLOPs per optimizer step (hjepa_core.training.trainer)
FLOPS_TOTAL = "flops_total"  # ... times its steps: the training compute C of a scaling law


@dataclass(frozen=True)
class Compute:
    """What a stage (or part of one) cost: seconds of wall clock, CPU and GPU."""

    wall_s: float = 0.0
    cpu_s: float = 0.0
    gpu_s: float = 0.0

    def __add__(self, other: Compute) -> Compute:
        return Compute(*(getattr(self, f) + getattr(other, f) for f in FIELDS))

    def to_dict(self) -> dict[str, float]:
        return {name: round(value, 6) for name, value in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> Compute:
        """From `to_dict`'s form; missing or non-numeric fields count 0 (a record written before them)."""
        values = values or {}
        return cls(**{f: float(values[f]) for f in FIELDS
                      if isinstance(values.get(f), int | float) and not isinstance(values.get(f), bool)})

    @classmethod
    def total(cls, parts: list[Compute]) -> Compute:
        return sum(parts, cls())


def _cpu_seconds() -> float:
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


class ComputeMeter:
    """A running measurement (module doc): started when made, read any number of times."""

    def __init__(self) -> None:
        self.wall_start = time.perf_counter()
        self.cpu_start = _cpu_seconds()

    def read(self, gpus: int = 0) -> Compute:
        """What was used since the start; `gpus`: the CUDA devices the work ran on (0 on CPU)."""
        wall = time.perf_counter() - self.wall_start
        return Compute(wall_s=wall, cpu_s=max(0.0, _cpu_seconds() - self.cpu_start), gpu_s=wall * max(0, gpus))


def measured(fn: Callable[[], T], gpus: Callable[[], int] | int = 0) -> tuple[T, Compute]:
    """`fn()` and what it cost; `gpus` (a count, or a function asked after `fn` ran) as in `read`."""
    meter = ComputeMeter()
    result = fn()
    return result, meter.read(gpus() if callable(gpus) else gpus)


def count_flops(fn: Callable[[], T]) -> tuple[T, int]:
    """`fn()` under torch's FLOP counter and the FLOPs it counted (module doc: what is counted).
    The counter only observes: the result (and every RNG draw) is what `fn()` gives without it."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        result = fn()
    return result, int(counter.get_total_flops())
