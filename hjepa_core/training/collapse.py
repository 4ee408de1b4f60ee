"""The collapse detector (§XIII-B): flags a run whose embeddings stop varying across samples.

A batch is *collapsed* when its mean per-dimension std falls below `min_std` or its RankMe below
`min_rankme`. The detector checks at every logging step after `warmup_steps` and declares the run
collapsed after `patience` consecutive collapsed checks; with `stop` the trainer then ends the run
early, writes its final checkpoint marked `collapsed`, and the team spends no more compute on it.
"""

from __future__ import annotations

from torch import Tensor

from hjepa_core.configs.train import CollapseConfig
from hjepa_core.training.metrics import dimension_std, rankme


def is_collapsed(std_mean: float, rank: float, cfg: CollapseConfig) -> bool:
    """Is one batch's embedding collapsed by the config's thresholds?"""
    return std_mean < cfg.min_std or rank < cfg.min_rankme


class CollapseDetector:
    def __init__(self, cfg: CollapseConfig) -> None:
        self.cfg = cfg
        self.streak = 0  # consecutive collapsed checks
        self.collapsed_at: int | None = None  # the step collapse was declared

    @property
    def collapsed(self) -> bool:
        return self.collapsed_at is not None

    @property
    def should_stop(self) -> bool:
        return self.collapsed and self.cfg.stop

    def update(self, step: int, std_mean: float, rank: float) -> bool:
        """Record one check; returns whether the run is (now) declared collapsed."""
        if step < self.cfg.warmup_steps or self.collapsed:
            return self.collapsed
        self.streak = self.streak + 1 if is_collapsed(std_mean, rank, self.cfg) else 0
        if self.streak >= self.cfg.patience:
            self.collapsed_at = step
        return self.collapsed

    def check(self, step: int, z: Tensor) -> bool:
        """`update` from an embedding batch z [N, d]."""
        return self.update(step, dimension_std(z)[0], rankme(z))

    def state_dict(self) -> dict:
        return {"streak": self.streak, "collapsed_at": self.collapsed_at}

    def load_state_dict(self, state: dict) -> None:
        self.streak = int(state["streak"])
        self.collapsed_at = state["collapsed_at"]
