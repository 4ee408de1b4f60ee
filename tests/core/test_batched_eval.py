"""Batched closed-loop evaluation: episodes played in lockstep are the episodes played one after another.

What is equal, exactly:
- with the test doubles (every planner kind that batches: flat, hierarchical with level 2 predicted or
  planned, proposal, the flat planner around a proposal, random, MPC), every episode's seed, actions,
  distances and successes are bit-identical, for episodes of different lengths (they drop out of the batch
  at different steps) and whatever other episodes share the batch;
- with a real (freshly initialised) H-JEPA on Push, every action within 1e-5 of the sequential one: the
  per-episode work runs row by row, only the candidates' rollouts are batched, and on CPU a row of a batched
  matrix product rounds as it does alone, so in practice the actions are identical too;
- the evaluate stage's metrics, planning time aside, and the episode seeds.
"""

import numpy as np
import pytest
import torch

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.evaluation import EvalConfig, EvalSpec
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.configs.seeds import trajectory_seed
from hjepa_core.envs import make_env
from hjepa_core.envs.tabletop import STATE_DIM
from hjepa_core.evaluation.episode import run_batch, run_episode, supports_batch
from hjepa_core.evaluation.evaluate import evaluate_model, torch_threads
from hjepa_core.logging import MemoryLogger
from hjepa_core.planning import make_planner
from tests.core.planning_double import KinematicDouble, MacroDouble, ProposalDouble
from tests.core.test_evaluation import SimStateTripwire


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Planning's small batched ops run fastest on one thread; on a shared CPU more can be many times slower."""
    with torch_threads(1):
        yield


REACH = EnvConfig(task="reach", obs_mode="state", episode_steps=12)
SEEDS = [trajectory_seed(7, i) for i in range(3)]
LENGTHS = [12, 5, 9]  # episodes that end at different steps drop out of the batch at different steps

PLANNERS = {
    "flat": (lambda: KinematicDouble(REACH), {}),
    "hierarchical": (lambda: KinematicDouble(REACH), {}),
    "hierarchical-plan": (lambda: MacroDouble(REACH), {"level2": "plan"}),
    "proposal": (lambda: ProposalDouble(REACH), {}),
    "flat-around-proposal": (lambda: ProposalDouble(REACH), {}),
    "random": (lambda: None, {}),
    "mpc": (lambda: None, {}),
}


def _planner(name):
    model_fn, extra = PLANNERS[name]
    kind = name.split("-")[0]
    return make_planner(PlannerConfig(kind=kind, **extra), model_fn(), REACH)


def _envs(lengths, wrap=lambda env: env):
    return [wrap(make_env(REACH.model_copy(update={"episode_steps": n}))) for n in lengths]


def _sequential(planner, seeds, lengths):
    return [run_episode(env, planner, seed) for env, seed in zip(_envs(lengths), seeds)]


def _assert_same_episodes(batched, sequential, atol=0.0):
    assert [log.seed for log in batched] == [log.seed for log in sequential]
    for b, s in zip(batched, sequential):
        assert b.steps == s.steps and b.reads_state == s.reads_state
        if atol:
            np.testing.assert_allclose(np.stack(b.actions), np.stack(s.actions), rtol=0, atol=atol)
        else:
            assert np.array_equal(np.stack(b.actions), np.stack(s.actions))
            assert b.distances == s.distances
        assert b.successes == s.successes


@pytest.mark.parametrize("name", list(PLANNERS))
def test_batched_episodes_are_the_sequential_episodes_exactly(name):
    planner = _planner(name)
    sequential = _sequential(planner, SEEDS, LENGTHS)
    batched = run_batch(_envs(LENGTHS), planner, SEEDS, [False] * 3, [False] * 3)
    assert [log.steps for log in batched] == LENGTHS
    _assert_same_episodes(batched, sequential)
    assert len({log.distances[0] for log in batched}) == 3  # three different episodes, not one repeated


def test_an_episode_does_not_depend_on_the_others_in_its_batch():
    planner = _planner("hierarchical")
    alone = run_batch(_envs([12]), planner, SEEDS[:1], [False], [False])
    crowded = run_batch(_envs([7, 12, 10]), planner, [SEEDS[2], SEEDS[0], SEEDS[1]], [False] * 3, [False] * 3)
    _assert_same_episodes([crowded[1]], alone)
    other_seed = run_batch(_envs([12]), planner, SEEDS[1:2], [False], [False])
    assert not np.array_equal(np.stack(other_seed[0].actions), np.stack(alone[0].actions))  # seeds matter


@pytest.mark.parametrize("name", ["flat", "hierarchical", "random"])
def test_batched_learned_planners_never_touch_simulator_state(name):
    logs = run_batch(_envs(LENGTHS, SimStateTripwire), _planner(name), SEEDS, [True] * 3, [False] * 3)
    assert not any(log.reads_state for log in logs)


def test_the_batched_mpc_reads_state_and_says_so():
    planner = _planner("mpc")
    assert supports_batch(planner) and planner.reads_state
    with pytest.raises(AssertionError, match="simulator state was read"):
        run_batch(_envs(LENGTHS, SimStateTripwire), planner, SEEDS, [False] * 3, [False] * 3)
    assert all(log.reads_state for log in run_batch(_envs(LENGTHS), planner, SEEDS, [False] * 3, [False] * 3))


def test_the_oracle_is_played_one_episode_after_another():
    assert not supports_batch(make_planner(PlannerConfig(kind="oracle"), env=REACH))


@pytest.mark.parametrize("extra", [{"kind": "flat"}, {"kind": "hierarchical"}, {"kind": "hierarchical", "level2": "plan"}])
def test_a_real_model_plans_each_batched_episode_as_alone(extra):
    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.models import HJEPA

    push = EnvConfig(task="push", obs_mode="state", episode_steps=6)
    torch.manual_seed(0)
    model = HJEPA(ModelConfig(preset="nano", obs_mode="state", state_dim=STATE_DIM)).eval()
    planner = make_planner(PlannerConfig(**extra), model, push)
    seeds, envs = SEEDS, [make_env(push) for _ in SEEDS]
    sequential = [run_episode(make_env(push), planner, seed) for seed in seeds]
    batched = run_batch(envs, planner, seeds, [False] * 3, [False] * 3)
    _assert_same_episodes(batched, sequential, atol=1e-5)
    assert len({tuple(log.actions[0]) for log in batched}) == 3  # three different episodes, not one repeated


def test_the_evaluate_stage_gives_the_same_metrics_either_way():
    model = KinematicDouble(REACH)
    spec = EvalSpec(env=REACH, planner=PlannerConfig(kind="hierarchical"),
                    evaluation=EvalConfig(episodes=3, media_episodes=1, diversity_goals=2, prediction_windows=4,
                                          prediction_horizons=(1, 2), probe={"states": 0}))
    sequential_spec = spec.model_copy(update={"evaluation": spec.evaluation.model_copy(update={"batched": False})})
    logs = {True: MemoryLogger(), False: MemoryLogger()}
    batched = evaluate_model(spec, model, logs[True])
    sequential = evaluate_model(sequential_spec, model, logs[False])
    timing = {"plan_ms_per_action"}
    assert {k: v for k, v in batched.items() if k not in timing} == {k: v for k, v in sequential.items() if k not in timing}
    assert logs[True].series("episode_final_distance") == logs[False].series("episode_final_distance")
    assert batched["success_rate"] > 0


def test_batched_is_the_default_and_leaves_stored_specs_unchanged():
    spec = EvalSpec(env=REACH)
    assert spec.evaluation.batched
    assert "batched" not in spec.model_dump()["evaluation"]  # stored evaluate jobs keep their keys and hashes
    sequential = EvalSpec(env=REACH, evaluation={"batched": False})
    assert sequential.model_dump()["evaluation"]["batched"] is False
    assert EvalSpec.model_validate(sequential.model_dump()) == sequential


@pytest.mark.parametrize("name", ["flat", "hierarchical", "hierarchical-plan"])
def test_the_probe_scores_a_batch_of_states_as_each_state_alone(name):
    """The energy-landscape probe scores all its states in one batch (`scorer`, `level2_subgoals`):
    each state's energies and level-2 sub-goal are the ones the planner gives that state alone."""
    from hjepa_core.evaluation.probe import direction_candidates, level2_subgoals
    from hjepa_core.planning import ObservationStack

    planner = _planner(name)
    k, envs = planner.frame_stack, _envs(LENGTHS)
    histories = [ObservationStack.repeat(env.reset(seed=seed)[0], k) for env, seed in zip(envs, SEEDS)]
    goals = [ObservationStack.repeat(env.goal_observation(), k) for env in envs]
    candidates = direction_candidates(planner.cfg.cem.horizon, 4)
    alone_energy, alone_subgoal = [], []
    for goal, history, seed in zip(goals, histories, SEEDS):
        planner.reset(goal, seed)
        alone_energy.append(planner.scorer([history])(candidates[None])[0])
        z1 = planner.model.encode(history.batch())
        alone_subgoal.append(planner.subgoals(z1)[0] if name != "flat" else None)
    rows = [0, 1, 2]
    planner.reset_batch(goals, SEEDS)
    energy = planner.scorer(histories, rows)(candidates.expand(3, *candidates.shape))
    assert torch.equal(energy, torch.stack(alone_energy))
    assert len({float(e.max()) for e in energy}) == 3  # each state has its own energy
    if name != "flat":
        assert torch.equal(level2_subgoals(planner, histories, rows), torch.cat(alone_subgoal))
