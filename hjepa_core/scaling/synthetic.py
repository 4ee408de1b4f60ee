"""Simulated sweeps from a known law: what a fit should recover (tests, benchmark, power analysis).

Each run sits at one setting of a full factorial grid of factor levels (tiled evenly when there are
more runs than settings), its failure rate is the law's y, and its observed success rate is
Binomial(episodes, 1 - y) / episodes, the noise of evaluating a planner over a finite set of episodes.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hjepa_core.scaling.law import power_law_sum


@dataclass(frozen=True)
class TrueLaw:
    """Known parameters of y = epsilon + sum_i a_i x_i^-alpha_i over named factor levels."""

    levels: Mapping[str, Sequence[float]]
    epsilon: float
    coefficients: Sequence[float]
    exponents: Sequence[float]

    @property
    def factors(self) -> tuple[str, ...]:
        return tuple(self.levels)

    def params(self) -> dict[str, float]:
        """The truth keyed like a fit's params: epsilon, a_F, alpha_F."""
        out = {"epsilon": self.epsilon}
        out.update({f"a_{f}": float(a) for f, a in zip(self.factors, self.coefficients)})
        out.update({f"alpha_{f}": float(al) for f, al in zip(self.factors, self.exponents)})
        return out


# Eq. 15 on a small sweep: failure rates between about 0.28 and 0.71 across the grid.
EQ15_EXAMPLE = TrueLaw(
    levels={"P": (1e6, 3e6, 1e7, 3e7, 1e8), "D": (1e4, 3e4, 1e5, 2e5), "L": (1, 2, 3)},
    epsilon=0.05,
    coefficients=(10.0, 2.0, 0.3),
    exponents=(0.3, 0.25, 1.0),
)


def simulate_runs(
    law: TrueLaw, n_runs: int, episodes: int, rng: np.random.Generator, success: str = "success"
) -> dict[str, np.ndarray]:
    """A table of n_runs runs: one column per factor, `success` (a rate) and `episodes`."""
    settings = np.array(list(itertools.product(*law.levels.values())), dtype=float)
    if n_runs >= len(settings):
        rows = np.resize(np.arange(len(settings)), n_runs)
    else:
        rows = rng.choice(len(settings), size=n_runs, replace=False)
    x = settings[rng.permutation(rows)]
    failure = power_law_sum(x, law.epsilon, np.asarray(law.coefficients), np.asarray(law.exponents))
    if (failure < 0).any() or (failure > 1).any():
        raise ValueError("the law's failure rate leaves [0, 1] on these levels; choose other parameters")
    n = np.full(n_runs, episodes)
    table = {f: x[:, i] for i, f in enumerate(law.factors)}
    table[success] = rng.binomial(n, 1.0 - failure) / n
    table["episodes"] = n.astype(float)
    return table
