"""The energy-landscape probe on hand-made models whose energy is known (tests/core/planning_double.py)."""

from __future__ import annotations

import torch

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.evaluation import ProbeConfig
from hjepa_core.configs.planner import Level2PlanConfig, MacroCEMConfig, PlannerConfig
from hjepa_core.configs.seeds import EVALUATION_SEED_BASE, VALIDATION_SEED_BASE, evaluation_seed, validation_seed
from hjepa_core.envs.tabletop import STATE_LAYOUT
from hjepa_core.evaluation.probe import direction_candidates, probe_model
from tests.core.planning_double import SCALE, KinematicDouble, MacroDouble

REACH = EnvConfig(task="reach", obs_mode="state")
WALL = EnvConfig(task="wall", obs_mode="state")
PROBE = ProbeConfig(states=8)
FLAT = PlannerConfig(kind="flat", device="cpu")


class ReversedDouble(KinematicDouble):
    """Believes every action moves the end-effector the opposite way: its energy ranks backwards."""

    def rollout(self, z1, actions, subgoal):
        return super().rollout(z1, -actions, subgoal)


class RetreatingDouble(KinematicDouble):
    """Its level 2 proposes a sub-goal as far from the goal as the faithful one is toward it."""

    def propose_subgoal(self, z, z_goal, level=2):
        toward = super().propose_subgoal(z, z_goal, level)
        return 2 * z - toward


class BlockStillDouble(KinematicDouble):
    """Its latent holds the pusher and the block (from the state vector), and it believes the block never moves."""

    def __init__(self, env: EnvConfig, **kw) -> None:
        super().__init__(env, **kw)
        self.latent_dims = (6,) * self.levels
        self.lift_maps = [torch.eye(6) for _ in range(self.levels - 1)]

    def encode(self, obs):
        state = obs["state"][:, -1].float()
        return SCALE * torch.cat([state[:, STATE_LAYOUT["ee_pos"]], state[:, STATE_LAYOUT["block_pos"]]], dim=-1)

    def rollout(self, z1, actions, subgoal):
        pusher = super().rollout(z1[:, :3], actions, subgoal)
        return torch.cat([pusher, z1[:, None, 3:].expand_as(pusher)], dim=-1)


class EuclideanMacroDouble(MacroDouble):
    """The macro-action double with identity lifts: its level-2 energy is the true distance to the target."""

    def __init__(self, env: EnvConfig, **kw) -> None:
        super().__init__(env, **kw)
        self.lift_maps = [torch.eye(3)]


class WallBlindDouble(EuclideanMacroDouble):
    """Its level 2 believes macro-actions go straight through the wall (level 1 still knows it): level-2
    CEM then plans into the wall, and the model scores that plan better than the expert's way round."""

    def macro_rollout(self, z2, macro_actions):
        z, out = self.unlift(z2, 2), []
        for move in macro_actions.unbind(1):
            z = torch.minimum(torch.maximum(z + move, self.low), self.high)
            out.append(self.lift(z, 2))
        return torch.stack(out, 1)


class MotionDouble(KinematicDouble):
    """Its latent carries the end-effector velocity (scaled up), the failure the probe was built to show:
    the still goal has zero velocity, so every moving candidate looks far from it."""

    VELOCITY_WEIGHT = 5.0

    def __init__(self, env: EnvConfig, **kw) -> None:
        super().__init__(env, **kw)
        self.latent_dims = (6,) * self.levels
        self.lift_maps = [torch.eye(6) for _ in range(self.levels - 1)]
        self.dt = env.control_dt_s

    def encode(self, obs):
        proprio = obs["proprio"][:, -1].float()
        return torch.cat([SCALE * proprio[:, :3], self.VELOCITY_WEIGHT * proprio[:, 3:6]], dim=-1)

    def rollout(self, z1, actions, subgoal):
        positions = super().rollout(z1[:, :3], actions, subgoal)
        previous = torch.cat([z1[:, None, :3], positions[:, :-1]], dim=1)
        velocity = (positions - previous) / SCALE / self.dt * self.VELOCITY_WEIGHT
        return torch.cat([positions, velocity], dim=-1)


def test_candidates_are_the_26_unit_directions_held_over_the_horizon():
    actions = direction_candidates(horizon=5, action_dim=4)
    assert actions.shape == (26, 5, 4)
    torch.testing.assert_close(actions[..., :3].norm(dim=-1), torch.ones(26, 5))
    assert (actions[..., 3] == 0).all()
    assert len({tuple(a[0, :3].tolist()) for a in actions}) == 26


def test_a_faithful_energy_ranks_like_the_outcome_and_its_subgoals_lead_to_the_goal():
    figures = probe_model(KinematicDouble(REACH, frame_stack=1), FLAT, REACH, PROBE)
    assert figures["probe_rank_corr"] > 0.9
    assert figures["probe_best_improves"] == 1.0
    assert figures["probe_best_regret_m"] < 0.02
    assert figures["probe_static_corr_still"] > 0.9
    assert figures["probe_subgoal_toward_goal"] == 1.0
    assert figures["probe_subgoal_expert_rank"] > 0.9  # it proposes what the scripted reach does
    assert figures["probe_states"] == PROBE.states


def test_a_subgoal_away_from_the_expert_is_caught():
    figures = probe_model(RetreatingDouble(REACH, frame_stack=1), FLAT, REACH, PROBE)
    assert figures["probe_subgoal_expert_rank"] < 0.2
    assert figures["probe_subgoal_toward_goal"] == 0.0


def test_a_reversed_energy_is_caught():
    figures = probe_model(ReversedDouble(REACH, frame_stack=1), FLAT, REACH, PROBE)
    assert figures["probe_rank_corr"] < -0.5  # not -1: the workspace walls clip some candidates
    assert figures["probe_best_improves"] == 0.0


def test_motion_in_the_latent_drags_the_rank_correlation_down():
    faithful = probe_model(KinematicDouble(REACH, frame_stack=1), FLAT, REACH, PROBE)
    motion = probe_model(MotionDouble(REACH, frame_stack=1, levels=1), FLAT, REACH, PROBE)
    assert motion["probe_rank_corr"] < faithful["probe_rank_corr"] - 0.3
    # a still view of the same end states ranks them as well as the faithful model does
    assert motion["probe_static_corr_still"] > 0.9 > motion["probe_static_corr_moving"]
    assert "probe_subgoal_toward_goal" not in motion  # a one-level model proposes no sub-goal


def test_the_contact_figure_catches_a_model_that_never_moves_the_block():
    push = EnvConfig(task="push", obs_mode="state")
    blind = probe_model(KinematicDouble(push, frame_stack=1), FLAT, push, PROBE)
    still = probe_model(BlockStillDouble(push, frame_stack=1), FLAT, push, PROBE)
    assert blind["probe_contact"] == 0.5  # its latent has no block: the two outcomes look the same
    assert still["probe_contact"] < 0.2  # its rollouts match the block left where it was
    assert "probe_contact" not in probe_model(KinematicDouble(REACH, frame_stack=1), FLAT, REACH, PROBE)


def test_the_probe_runs_on_validation_seeds_only():
    assert validation_seed(0) == VALIDATION_SEED_BASE > evaluation_seed(21473, 99_999) >= EVALUATION_SEED_BASE
    assert validation_seed(2**32 - VALIDATION_SEED_BASE - 1) == 2**32 - 1


def test_a_level2_model_blind_to_the_wall_is_caught_misjudging_its_own_search():
    """Level-2 CEM's own plan, run in the simulator: a level 2 that knows the wall rarely scores it above the
    expert's way round when its true outcome is worse (only where its chunks are not held actions, on which the
    double is not exact); one that believes in going through the wall does so in many states and ends farther.
    Plans of 8 macro-actions (40 steps), so that from every probe state a plan can reach through the wall."""
    probe = ProbeConfig(states=16)
    planner = FLAT.model_copy(update={"level2_plan": Level2PlanConfig(cem=MacroCEMConfig(horizon=8))})
    faithful = probe_model(EuclideanMacroDouble(WALL, frame_stack=1), planner, WALL, probe)
    blind = probe_model(WallBlindDouble(WALL, frame_stack=1), planner, WALL, probe)
    assert faithful["probe_l2_plan_misjudged"] <= 0.15
    assert blind["probe_l2_plan_misjudged"] >= 0.3
    assert blind["probe_l2_plan_distance_m"] > faithful["probe_l2_plan_distance_m"] + 0.02
