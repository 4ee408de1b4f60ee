"""Scaling-law fit: seconds for a full fit (grid, multi-start, bootstrap, leave-one-out) of a simulated sweep.

`seconds` is wall-clock time; `cpu_seconds` is the CPU time of this process, the better number when
other jobs share the cores.

Default: 500 runs over P, D, L (Eq. 15), 200 episodes each, 1,000 bootstrap resamples. The runs are
drawn from known parameters (hjepa_core.scaling.synthetic.EQ15_EXAMPLE), so the result also says
which true parameters the intervals cover.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hjepa_core.configs.scaling import OBJECTIVES, ScalingFitConfig
from hjepa_core.scaling import fit_scaling_law, plot_fit
from hjepa_core.scaling.synthetic import EQ15_EXAMPLE, TrueLaw, simulate_runs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=500)
    parser.add_argument("--factors", type=int, default=3, choices=(1, 2, 3), help="the first k of P, D, L")
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-loo", action="store_true", help="time without the leave-one-out refits")
    parser.add_argument("--objective", choices=OBJECTIVES, default="wls", help="the fit objective (wls: the default)")


def _first_factors(law: TrueLaw, k: int) -> TrueLaw:
    names = list(law.levels)[:k]
    return TrueLaw(
        levels={f: law.levels[f] for f in names},
        epsilon=law.epsilon,
        coefficients=law.coefficients[:k],
        exponents=law.exponents[:k],
    )


def run(args: argparse.Namespace) -> dict:
    law = _first_factors(EQ15_EXAMPLE, args.factors)
    table = simulate_runs(law, args.runs, args.episodes, np.random.default_rng(args.seed))
    config = ScalingFitConfig(
        objective=args.objective, n_bootstrap=args.bootstrap, seed=args.seed, leave_one_out=not args.no_loo
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    fit = fit_scaling_law(table, "success", law.factors, transform="1-x", episodes="episodes", config=config)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    start = time.perf_counter()
    png = plot_fit(fit)
    plot_seconds = time.perf_counter() - start
    truth = law.params()
    covered = [
        name
        for name, est in fit.params.items()
        if est.identified and est.lo is not None and est.lo <= truth[name] <= est.hi
    ]
    return {
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu_seconds, 3),  # this process only: what the fit costs on a busy machine
        "plot_seconds": round(plot_seconds, 3),
        "plot_bytes": len(png),
        "runs": args.runs,
        "factors": args.factors,
        "bootstrap": args.bootstrap,
        "leave_one_out": not args.no_loo,
        "objective": args.objective,
        "cpu_count": os.cpu_count(),
        "r2": round(fit.r2, 4),
        "converged": fit.convergence["converged"],
        "bootstrap_converged_fraction": fit.convergence["bootstrap_converged_fraction"],
        "truth_covered": f"{len(covered)}/{len(fit.params)}",
        "estimates": {name: round(est.value, 4) for name, est in fit.params.items() if est.value is not None},
        "truth": truth,
    }
