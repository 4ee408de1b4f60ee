"""Planner configs: CEM (paper Table VII), the Eq. 14 objective, and the manual MPC baseline (§VII-C).

`PlannerConfig.kind` picks the planner:

- `flat`: level-1 CEM toward the final goal embedding (the paper's single-level JEPA planner).
- `hierarchical`: Algorithm 1 — the upper level(s) give a sub-goal, level-1 CEM plans toward it. The
  default; an experiment spec that leaves `kind` unset plans a one-level model flat. `level2` says how
  level 2 gives it: `plan` searches macro-action sequences at level 2 and takes the first predicted state
  (HWM), `predict` regresses it with the paper's Eq. 7.
- `proposal`: the model's action proposal alone, toward the final goal: no CEM, no energy. An ablation
  (models built with `model.action_proposal`): what planning adds to the cloned policy.
- `mpc`: the manual baseline — CEM over an analytical tabletop model with hand-engineered costs. Reads
  simulator state (it is a baseline, not a learned planner).
- `oracle`: CEM over copies of the true simulator with the MPC costs. Reads simulator state; an UPPER BOUND
  on what planning with a perfect model could achieve, never a result of the method.
- `random`: uniformly random actions; a floor.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationInfo, field_validator

from hjepa_core.configs.base import StrictModel
from hjepa_core.configs.train import MACRO_ROLLOUT_STEPS

PlannerKind = Literal["flat", "hierarchical", "proposal", "mpc", "oracle", "random"]
LEARNED_KINDS: frozenset[str] = frozenset({"flat", "hierarchical", "proposal"})
STATE_READING_KINDS: frozenset[str] = frozenset({"mpc", "oracle"})


class CEMConfig(StrictModel):
    """Cross-entropy method over action sequences in [-1, 1]^A (defaults: Table VII)."""

    samples: int = Field(64, ge=1, description="candidate sequences per iteration")
    elites: int = Field(4, ge=1, description="best candidates the sampling distribution is refit to")
    iterations: int = Field(3, ge=1)
    horizon: int = Field(8, ge=1, description="planned steps; only the first is executed (receding horizon)")
    std_init: float = Field(0.5, gt=0, description="sampling std at the start of every replanning step")
    std_floor: float = Field(0.05, ge=0, description="lower bound on the refit std, so CEM keeps exploring")
    action_norm_bound: float | None = Field(
        1.0, gt=0, description="L2 bound on each sampled action vector (None: only the [-1, 1] box)"
    )
    warm_start: bool = Field(True, description="start each step from the previous mean shifted by one step")
    proposal_start: bool = Field(
        True, description="start each step's sampling mean at the model's action proposal rolled out over the "
        "horizon, instead of the warm start (models built with an action proposal)"
    )
    noise_beta: float = Field(
        0.0, ge=0, le=4, description="sampling noise with power spectrum 1/f^beta along the horizon: 0 is white "
        "noise (the paper's CEM); around 2, iCEM's colored noise, smooth candidates that can make a detour"
    )
    keep_elites: int = Field(
        0, ge=0, description="the best candidates of each iteration that join the next iteration's samples "
        "(iCEM's elite carry-over; 0: the paper's CEM, every iteration samples afresh)"
    )

    @field_validator("elites")
    @classmethod
    def _elites_within_samples(cls, elites: int, info: ValidationInfo) -> int:
        samples = info.data.get("samples")
        if samples is not None and elites > samples:
            raise ValueError(f"elites ({elites}) must not exceed samples ({samples})")
        return elites

    @field_validator("keep_elites")
    @classmethod
    def _kept_within_samples(cls, kept: int, info: ValidationInfo) -> int:
        samples = info.data.get("samples")
        if samples is not None and kept >= samples:
            raise ValueError(f"keep_elites ({kept}) must be below samples ({samples})")
        return kept

    @field_validator("std_floor")
    @classmethod
    def _floor_below_init(cls, floor: float, info: ValidationInfo) -> float:
        init = info.data.get("std_init")
        if init is not None and floor > init:
            raise ValueError(f"std_floor ({floor}) must not exceed std_init ({init})")
        return floor


class ObjectiveConfig(StrictModel):
    """Eq. 14: J = -sum_tau gamma^tau d(z_tau, z_goal) - lambda_a sum_tau ||a_tau||^2."""

    discount: float = Field(1.0, gt=0, le=1, description="gamma of Eq. 14")
    action_penalty: float = Field(0.01, ge=0, description="lambda_a of Eq. 14")
    distance: Literal["l1", "l2"] = Field("l1", description="latent energy; l1 as in V-JEPA 2-AC")
    subgoal_score: Literal["stride", "horizon"] = Field(
        "stride",
        description="hierarchical: compare the lifted rollout with the sub-goal at t+K only (where the sub-goal "
        "is meant to be reached) or at every step of the horizon",
    )
    proposal_weight: float = Field(
        1.0, ge=0, description="lambda_pi: weight of each candidate's squared distance from the action proposal "
        "at its predicted states (models built with one); 0 lets the energy alone choose"
    )
    final_goal_weight: float = Field(
        1.0,
        ge=0,
        description="hierarchical: weight of the flat planner's distance to the final goal (level 1, whole "
        "horizon) added to the sub-goal term. It corrects a wrong sub-goal (a weakly trained level 2 needs it), "
        "and it is greedy: where the way to the goal first leads away from it, as on the Wall task, it leads "
        "into the wall, so there 0 scores against the sub-goal alone (docs/results.md, 'Planning in the "
        "world model')",
    )


Level2Mode = Literal["predict", "plan"]


class MacroCEMConfig(CEMConfig):
    """Level-2 CEM over macro-actions (its own defaults, so that a spec that sets one field keeps the others):
    `horizon` counts macro-actions (K env steps each), each one primitive action in the env's box held for K
    steps. Colored noise (iCEM), the box without a norm bound and the elites carried from one iteration and one
    step to the next (iCEM) let its samples make and keep the long, turning moves of a detour (measured on a
    hand-made level 2 with the wall task's wall: docs/results.md, "Planning in the world model")."""

    samples: int = Field(256, ge=1, description="candidate macro-action sequences per iteration")
    elites: int = Field(16, ge=1, description="best candidates the sampling distribution is refit to")
    iterations: int = Field(5, ge=1)
    horizon: int = Field(
        MACRO_ROLLOUT_STEPS, ge=1, description="macro-actions planned (K env steps each); only the first is due. "
        "The default is the macro rollout level 2 is trained over (`train.macro_rollout_steps`): beyond it level 2's "
        "predictions are untrained, and on Doors success falls when it plans further (docs/results.md#doors-level2-horizon)",
    )
    action_norm_bound: float | None = Field(None, gt=0, description="L2 bound on each held action (None: the box)")
    noise_beta: float = Field(2.0, ge=0, le=4, description="colored sampling noise along the macro-actions (iCEM)")
    keep_elites: int = Field(8, ge=0, description="elites carried into the next iteration and the next step's plan")
    proposal_start: bool = Field(False, description="unused at level 2 (the proposal acts at level 1)")


class Level2PlanConfig(StrictModel):
    """Level-2 CEM (`planner.level2: plan`, `hjepa_core.planning.level2`): sequences of macro-actions, each
    one primitive action held for K steps, rolled out by level 2 toward the goal's level-2 latent."""

    cem: MacroCEMConfig = Field(default_factory=MacroCEMConfig)
    final_weight: float = Field(
        1.0, ge=0, description="weight of the level-2 energy's distance to the goal after the last macro-action",
    )
    path_weight: float = Field(
        0.1, ge=0, description="weight of the distances to the goal summed over every macro-action (discounted "
        "by objective.discount, like Eq. 14): among plans that arrive, it prefers the one that arrives first; "
        "alone it is a greedy energy, which a detour's first moves away from the goal cannot satisfy",
    )
    subgoal_step: int = Field(
        1, ge=1, le=64, description="which predicted state of the best sequence level 1 gets as its sub-goal: "
        "1 is the state after the first macro-action, K env steps on; 2 lies 2K on, beyond level 1's reach",
    )


# The manual MPC's CEM: its own defaults, tuned with its costs (MPCConfig), not Table VII's of the learned
# planners. A copy is each MPCConfig's default, so that one config's change never reaches another.
MPC_CEM = CEMConfig(samples=128, elites=8, iterations=4, horizon=15, std_init=0.6)


class ReachCostConfig(StrictModel):
    """Hand-engineered Reach cost: distance of the end-effector to the target."""

    distance_weight: float = Field(1.0, ge=0)
    terminal_weight: float = Field(2.0, ge=0, description="extra weight on the distance at the horizon end")
    action_weight: float = Field(0.001, ge=0)


class PushCostConfig(StrictModel):
    """Hand-engineered Push cost: block to goal, plus shaping that brings the end-effector behind the block."""

    block_weight: float = Field(10.0, ge=0, description="block-to-goal distance")
    terminal_weight: float = Field(10.0, ge=0, description="extra weight on block-to-goal at the horizon end")
    approach_weight: float = Field(1.0, ge=0, description="end-effector to the pre-push point behind the block")
    height_weight: float = Field(1.0, ge=0, description="end-effector height above the block's centre height")
    standoff_m: float = Field(0.01, ge=0, description="gap between end-effector and block at the pre-push point")
    action_weight: float = Field(0.001, ge=0)


class ContactModelConfig(StrictModel):
    """Simplified pushing contact of the analytical model: the end-effector sphere pushes the block, seen from
    above as a disc, quasi-statically (the block moves only while pushed and never rotates)."""

    block_radius_scale: float = Field(
        1.41, ge=1.0, le=1.5, description="the block's contact radius over its half size (1: inscribed, 1.41: corners)"
    )
    push_efficiency: float = Field(
        1.0, gt=0, le=1, description="fraction of the penetration the block moves away (1: rigid, no slip)"
    )
    substeps: int = Field(2, ge=1, le=20, description="contact checks per control step along the straight move")


class MPCConfig(StrictModel):
    """The manual MPC baseline's tuning knobs (§VII-C: cost weights, planning horizon, constraint penalties).

    Tuned on seeds from the `trajectory_seed` range only (data seed 7), never on evaluation seeds: the
    corner radius of the block (it arrives at random yaw) and a 15-step horizon (30 cm of travel, enough to
    walk around the block) took Push from 92.5 % to 100 % of 40 tuning episodes.
    """

    cem: CEMConfig = Field(default_factory=MPC_CEM.model_copy)
    reach: ReachCostConfig = Field(default_factory=ReachCostConfig)
    push: PushCostConfig = Field(default_factory=PushCostConfig)
    contact: ContactModelConfig = Field(default_factory=ContactModelConfig)


class PlannerConfig(StrictModel):
    """Which planner, and its settings. `cem` and `objective` serve the learned planners; `mpc` the baselines."""

    kind: PlannerKind = Field("hierarchical", description="left unset in an experiment spec, flat when its model has one level")
    level2: Level2Mode = Field(
        "predict", description="hierarchical: how level 2 gives level 1 its sub-goal. `predict`: the paper's "
        "Eq. 7 predictor regresses it from the current and goal latents; `plan`: level-2 CEM over macro-action "
        "sequences, their first predicted state (models with latent macro-actions; measured against predict "
        "in docs/results.md, 'Planning in the world model')",
    )
    level2_plan: Level2PlanConfig = Field(default_factory=Level2PlanConfig, description="level-2 CEM (level2: plan)")
    use_proposal: bool = Field(
        True, description="flat and hierarchical: plan around the model's action proposal where it has one (CEM "
        "starts at its rollout, `cem.proposal_start`, and candidates pay `objective.proposal_weight` for leaving "
        "it); false: the paper's plain CEM, on the world model's energy alone",
    )
    cem: CEMConfig = Field(default_factory=CEMConfig)
    objective: ObjectiveConfig = Field(default_factory=ObjectiveConfig)
    mpc: MPCConfig = Field(default_factory=MPCConfig)
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto: a loaded checkpoint runs on CUDA when present, else CPU; an in-memory model stays where it is")

    @property
    def reads_state(self) -> bool:
        """Whether this planner reads simulator state (baselines only; the report says which did)."""
        return self.kind in STATE_READING_KINDS
