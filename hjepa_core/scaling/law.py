"""The scaling law: y = epsilon + sum_i a_i * x_i^-alpha_i, with Eq. 15 as its default instance.

Eq. 15 of the paper reads 1 - R(P, D, L) ~ a P^-alpha + b D^-beta + c L^-gamma + epsilon: the target is
one minus planning success, the factors are parameters P, trajectories D and hierarchy levels L.
Here every factor i has a coefficient a_i and an exponent alpha_i (so b, c, beta, gamma of the paper are
a_D, a_L, alpha_D, alpha_L), and any table column can serve as a factor; `C`, training compute in
FLOPs, is the one-factor law y = epsilon + a_C C^-alpha_C that compute-optimal analyses fit.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hjepa_core.compute import FLOPS_TOTAL

EQ15_FACTORS: tuple[str, ...] = ("P", "D", "L")
EQ15_TRANSFORM = "1-x"  # the fitted quantity is the failure rate 1 - R
COMPUTE_FACTOR = "C"  # training compute in FLOPs, as the Chinchilla analyses fit loss against it
# The metrics under which a training run reports the model factors it knows (the train stage counts
# the parameters of the model it built and the trajectories it loaded, and the trainer the FLOPs of
# its steps: `hjepa_core.compute`); fits over stored runs read them. C is total training FLOPs, not
# CPU-seconds: FLOPs do not depend on the hardware, the threads or the machine's load, and they are
# what Chinchilla's C = 6 N D counts (matrix products, forward and backward).
FACTOR_METRICS: dict[str, str] = {"P": "params", "D": "trajectories", COMPUTE_FACTOR: FLOPS_TOTAL}

# A target transform maps the stored metric to the fitted y (Eq. 15 fits 1 - success).
TARGET_TRANSFORMS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "x": lambda v: v,
    "1-x": lambda v: 1.0 - v,
}


def power_law_sum(x: np.ndarray, epsilon: np.ndarray, coefficients: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """Eq. 15, generalised to k factors: y = epsilon + sum_i a_i * x_i^-alpha_i.

    x has shape (n, k) with positive entries; epsilon is a scalar and coefficients (a_i) and exponents
    (alpha_i) have shape (k,), giving y of shape (n,). Batched parameters broadcast: epsilon (B,),
    coefficients and exponents (B, k) give y of shape (B, n).
    """
    x = np.asarray(x, dtype=float)
    epsilon = np.asarray(epsilon, dtype=float)
    coefficients = np.asarray(coefficients, dtype=float)
    exponents = np.asarray(exponents, dtype=float)
    terms = coefficients[..., None, :] * x ** (-exponents[..., None, :])
    return epsilon[..., None] + terms.sum(axis=-1)


def transform_target(values: np.ndarray, transform: str) -> np.ndarray:
    """Apply a named target transform ("x" or "1-x")."""
    if transform not in TARGET_TRANSFORMS:
        raise ValueError(f"transform must be one of {sorted(TARGET_TRANSFORMS)}, got {transform!r}")
    return TARGET_TRANSFORMS[transform](np.asarray(values, dtype=float))
