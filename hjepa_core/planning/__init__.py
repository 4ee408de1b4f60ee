"""Planners (paper §III-D, §IV-E, §VII-C, Algorithm 1).

Learned planners (`flat`, `hierarchical`, and the `proposal` ablation) and the `random` floor see
observations only; the baselines (`mpc`, and the `oracle` upper bound) read simulator state. `make_planner` builds any of them.
"""

from __future__ import annotations

from typing import Any

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.planner import LEARNED_KINDS, PlannerConfig
from hjepa_core.envs import make_env
from hjepa_core.envs.tabletop import ACTION_DIM
from hjepa_core.planning.cem import CEM, bound_actions, refit, shift
from hjepa_core.planning.flat import FlatPlanner
from hjepa_core.planning.hierarchical import HierarchicalPlanner
from hjepa_core.planning.mpc import ManualMPC, TabletopModel
from hjepa_core.planning.objective import latent_distance, planning_objective
from hjepa_core.planning.observations import ObservationStack
from hjepa_core.planning.oracle import OraclePlanner
from hjepa_core.planning.proposal import ProposalPlanner
from hjepa_core.planning.random_actions import RandomPlanner


def make_planner(cfg: PlannerConfig, model: Any | None = None, env: EnvConfig | None = None):
    """The planner of `cfg.kind`. Learned kinds need the world `model`; the baselines need the `env` config
    (the MPC reads its dynamics constants, the oracle copies its simulator)."""
    if cfg.kind in LEARNED_KINDS:
        if model is None:
            raise ValueError(f"planner.kind={cfg.kind!r} needs a checkpoint (a world model)")
        learned = {"flat": FlatPlanner, "hierarchical": HierarchicalPlanner, "proposal": ProposalPlanner}
        return learned[cfg.kind](cfg, model)
    if cfg.kind == "random":
        return RandomPlanner(ACTION_DIM, frame_stack=model.frame_stack if model is not None else 1)
    if env is None:
        raise ValueError(f"planner.kind={cfg.kind!r} needs the env config")
    if cfg.kind == "mpc":
        probe = make_env(env.model_copy(update={"obs_mode": "state"}))
        dynamics = probe.dynamics_summary()
        probe.close()
        return ManualMPC(cfg, dynamics)
    return OraclePlanner(cfg, env)


__all__ = [
    "CEM",
    "FlatPlanner",
    "HierarchicalPlanner",
    "ManualMPC",
    "ObservationStack",
    "OraclePlanner",
    "ProposalPlanner",
    "RandomPlanner",
    "TabletopModel",
    "bound_actions",
    "latent_distance",
    "make_planner",
    "planning_objective",
    "refit",
    "shift",
]
