"""Stage work: the three stages, what one stage job asks of the cluster, and its content key.

A stage's `key` is the content hash of its name, its payload and its upstream keys, so equal keys
mean equal work, done once for every run that needs it (`ExperimentSpec.stage_specs`).
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import Field

from hjepa_core.configs.base import StrictModel, content_hash

StageName = Literal["collect", "train", "evaluate"]
STAGES: tuple[StageName, ...] = ("collect", "train", "evaluate")
STAGE_KEY_LENGTH = 32  # hex chars of SHA-256: job identity across every sweep and owner

MAX_CPUS = 1024
MAX_GPUS = 64
MAX_MEMORY_MB = 4 * 1024 * 1024  # 4 TiB


class Resources(StrictModel):
    """What one stage job asks of the cluster (Ray's num_cpus, num_gpus, memory)."""

    num_cpus: float = Field(1.0, ge=0, le=MAX_CPUS)
    num_gpus: float = Field(0.0, ge=0, le=MAX_GPUS, description="fractions share a GPU (Ray semantics)")
    memory_mb: int = Field(2048, ge=0, le=MAX_MEMORY_MB)


class StageResources(StrictModel):
    """Per-stage resources. Defaults fit the embedded CPU machine; set train.num_gpus on a GPU cluster."""

    collect: Resources = Field(default_factory=lambda: Resources(num_cpus=1, memory_mb=2048))
    train: Resources = Field(default_factory=lambda: Resources(num_cpus=2, memory_mb=4096))
    evaluate: Resources = Field(default_factory=lambda: Resources(num_cpus=1, memory_mb=2048))


class StageSpec(StrictModel):
    """One unit of stage work. Equal keys mean equal work, done once for every run that needs it."""

    nul_checked_fields: ClassVar[frozenset[str]] = frozenset({"payload"})  # dumped from a validated spec

    stage: StageName
    key: str
    payload: dict[str, Any]
    depends_on: list[str] = Field(default_factory=list, description="keys of the upstream stages")
    resources: Resources = Field(default_factory=Resources)

    @classmethod
    def build(cls, stage: StageName, payload: dict[str, Any], depends_on: list[str] = (),
              resources: Resources | None = None) -> StageSpec:
        return cls(stage=stage, key=stage_key(stage, payload, list(depends_on)), payload=payload,
                   depends_on=list(depends_on), resources=resources or Resources())


def stage_key(stage: str, payload: dict[str, Any], depends_on: list[str]) -> str:
    """Content hash over the stage name, its payload and its upstream keys."""
    return content_hash({"stage": stage, "payload": payload, "depends_on": sorted(depends_on)},
                        length=STAGE_KEY_LENGTH)
