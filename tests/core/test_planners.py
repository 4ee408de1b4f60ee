"""Planners: Eq. 14, flat and hierarchical (Algorithm 1) planning with a kinematic test double, the manual MPC
baseline and its analytical model, the oracle, and bad planner configs."""

import numpy as np
import pytest
import torch

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.planner import CEMConfig, ObjectiveConfig, PlannerConfig
from hjepa_core.configs.seeds import trajectory_seed
from hjepa_core.envs import make_env
from hjepa_core.evaluation.episode import FrameBuffer, run_episode
from hjepa_core.evaluation.evaluate import torch_threads
from hjepa_core.evaluation.metrics import plan_diversity
from hjepa_core.planning import (
    FlatPlanner,
    HierarchicalPlanner,
    ManualMPC,
    ObservationStack,
    OraclePlanner,
    TabletopModel,
    make_planner,
    planning_objective,
)
from hjepa_core.planning.objective import PlanTargets, plan_score, upper_view
from tests.core.planning_double import KinematicDouble, MacroDouble


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Planning's small batched ops run fastest on one thread; on a shared CPU more can be many times slower."""
    with torch_threads(1):
        yield


TUNING_DATA_SEED = 7  # planner tests use seeds of the trajectory range, never evaluation seeds
REACH = EnvConfig(task="reach", obs_mode="state", episode_steps=40)
PUSH = EnvConfig(task="push", obs_mode="state", episode_steps=100)


def test_eq14_objective_matches_a_hand_computation():
    latents = torch.tensor([[[1.0, 3.0], [2.0, 2.0]]])  # N=1, H=2, D=2
    goal = torch.tensor([2.0, 2.0])
    actions = torch.tensor([[[1.0, 0.0], [0.0, 2.0]]])
    cfg = ObjectiveConfig(discount=0.5, action_penalty=0.1, distance="l1")
    # d_0 = mean(|1-2|, |3-2|) = 1, d_1 = 0; effort = 1 + 4 = 5
    assert planning_objective(latents, goal, actions, cfg).item() == pytest.approx(-(1.0 + 0.5 * 0.0) - 0.1 * 5)
    cfg = cfg.model_copy(update={"distance": "l2"})
    assert planning_objective(latents, goal, actions, cfg).item() == pytest.approx(-1.0 - 0.5)
    # a per-candidate goal [N, D] broadcasts over the horizon
    assert planning_objective(latents, goal[None], actions, cfg).shape == (1,)


def _goal_stack(env, k):
    return ObservationStack.repeat(env.goal_observation(), k)


@pytest.mark.parametrize("kind", ["flat", "hierarchical"])
def test_learned_planners_reach_the_target_with_a_faithful_model(kind):
    env = make_env(REACH)
    model = KinematicDouble(REACH, levels=2)
    planner = make_planner(PlannerConfig(kind=kind), model)
    log = run_episode(env, planner, seed=trajectory_seed(TUNING_DATA_SEED, 0))
    assert log.distances[0] > 0.1
    assert log.successes[-1], f"{kind} ended {log.distances[-1]:.3f} m from the target"


def test_hierarchical_planner_passes_the_level2_subgoal_into_level1():
    env = make_env(REACH)
    model = KinematicDouble(REACH, levels=2, stride=4)
    planner = HierarchicalPlanner(PlannerConfig(kind="hierarchical"), model)
    obs, _ = env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 1))
    planner.reset(_goal_stack(env, model.frame_stack), seed=0)
    buffer = FrameBuffer(model.frame_stack)
    buffer.reset(obs)
    step = planner.step(buffer.stack())
    proposed = model.calls["proposed"][-1]
    assert torch.equal(step.subgoal, proposed)  # returned with the action, for the episode log
    tokens = model.calls["rollout_subgoal"]
    assert len(tokens) == planner.cfg.cem.iterations
    for token in tokens:  # every CEM iteration's rollouts were conditioned on that very sub-goal
        assert token.shape == (planner.cfg.cem.samples, 3)
        assert torch.equal(token, proposed.expand_as(token))
    # and the sub-goal lies K steps of travel toward the goal, not at the goal
    here = model.encode(buffer.stack().batch())
    goal = model.encode_goal(_goal_stack(env, model.frame_stack).batch())
    sub = model.unlift(proposed, 2)
    assert (sub - here).norm() == pytest.approx(min(model.step * 4, (goal - here).norm().item()), rel=1e-4)


def test_hierarchical_scoring_compares_the_lifted_rollout_with_the_subgoal_at_t_plus_k():
    model = KinematicDouble(REACH, levels=2, stride=4)
    latents = torch.randn(5, 8, 3)
    view = upper_view(model, latents, "stride")
    assert torch.allclose(view, model.lift(latents[:, 3:4], 2))  # step t+4 of an 8-step rollout
    assert upper_view(model, latents, "horizon").shape == (5, 8, 3)
    three = KinematicDouble(REACH, levels=3, stride=2)  # strides (2, 4): due at steps t+2 and t+4
    view3 = upper_view(three, latents, "stride")
    assert view3.shape == (5, 1, 6)
    assert torch.allclose(view3[..., 3:], three.lift(latents[:, 3:4], 3))


def test_plan_score_is_eq14_toward_the_subgoal_plus_the_final_goal_and_proposal_terms():
    """J in one function: Eq. 14 on the lifted rollout toward s², the final-goal term, the proposal prior; the
    flat targets (no sub-goals) score Eq. 14 toward the final goal alone."""
    from tests.core.planning_double import ProposalDouble

    model = ProposalDouble(REACH, levels=2, stride=4)
    cfg = ObjectiveConfig(final_goal_weight=0.5, discount=0.9)
    z1, goal, subgoal = torch.randn(1, 3), torch.randn(1, 3), torch.randn(1, 3)
    targets = PlanTargets(z1=z1, token=subgoal, goal=goal, subgoals=(subgoal,)).per_candidate(6)
    actions = torch.rand(6, 8, 4) * 2 - 1
    latents = model.rollout(targets.z1, actions, targets.token)
    gamma = 0.9 ** torch.arange(8.0)
    to_subgoal = (model.lift(latents[:, 3], 2, target=True) - subgoal).abs().mean(-1)  # due at t+K = t+4
    to_goal = ((latents - goal).abs().mean(-1) * gamma).sum(-1)
    penalty = cfg.action_penalty * actions.pow(2).sum((1, 2))
    states = torch.cat([targets.z1[:, None], latents[:, :-1]], 1)
    prior = (actions - model.propose_action(states, targets.token[:, None])).pow(2).sum((1, 2))
    assert torch.allclose(plan_score(model, targets, actions, cfg), -to_subgoal - penalty - 0.5 * to_goal)
    assert torch.allclose(plan_score(model, targets, actions, cfg, proposal_weight=2.0),
                          -to_subgoal - penalty - 0.5 * to_goal - 2.0 * prior)
    flat = PlanTargets(z1=z1, token=goal, goal=goal).per_candidate(6)
    flat_latents = model.rollout(flat.z1, actions, flat.token)
    assert torch.allclose(plan_score(model, flat, actions, cfg), planning_objective(flat_latents, goal, actions, cfg))
    assert flat.subgoal is None and torch.equal(targets.subgoal, subgoal.expand(6, -1))


def test_three_level_planner_uses_both_upper_levels_and_reaches():
    env = make_env(REACH)
    model = KinematicDouble(REACH, levels=3, stride=2)
    planner = make_planner(PlannerConfig(kind="hierarchical"), model)
    log = run_episode(env, planner, seed=trajectory_seed(TUNING_DATA_SEED, 2))
    assert log.successes[-1]
    assert len(model.calls["proposed"]) == 2 * log.steps  # one sub-goal per upper level per step


def test_flat_planner_conditions_level1_on_the_final_goal_lifted_by_the_target_lifts():
    env = make_env(REACH)
    model = KinematicDouble(REACH, levels=2)
    env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 3))
    flat = FlatPlanner(PlannerConfig(kind="flat"), model)
    flat.reset(_goal_stack(env, model.frame_stack), seed=0)
    assert model.calls["lift_target"] == [True]
    flat.act(ObservationStack.repeat(env.goal_observation(), model.frame_stack))
    token = model.lift(flat.goals_z1, 2)
    assert model.calls["rollout_subgoal"] and all(torch.equal(t, token.expand_as(t)) for t in model.calls["rollout_subgoal"])


def test_hierarchical_planner_embeds_goals_and_scores_rollouts_with_the_target_lifts():
    env = make_env(REACH)
    model = KinematicDouble(REACH, levels=2)
    env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 3))
    planner = HierarchicalPlanner(PlannerConfig(kind="hierarchical"), model)
    planner.reset(_goal_stack(env, model.frame_stack), seed=0)
    assert model.calls["lift_target"] == [True]  # the goal, once per episode
    model.calls["lift_target"].clear()
    planner.act(_goal_stack(env, model.frame_stack))
    iterations = planner.cfg.cem.iterations
    # the current latent goes through the online lift; the double's proposal and every scored rollout through the target lift
    assert model.calls["lift_target"] == [False, True] + [True] * iterations


def test_different_goals_give_different_plans():
    env = make_env(REACH)
    model = KinematicDouble(REACH, levels=2)
    start, _ = env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 4))
    goals = []
    for i in range(5, 9):
        env.reset(seed=trajectory_seed(TUNING_DATA_SEED, i))
        goals.append(env.goal_observation())
    for kind in ("flat", "hierarchical"):
        planner = make_planner(PlannerConfig(kind=kind), model)
        firsts = []
        for goal in goals:
            planner.reset(ObservationStack.repeat(goal, model.frame_stack), seed=11)
            firsts.append(planner.act(ObservationStack.repeat(start, model.frame_stack)))
        assert plan_diversity(firsts) > 0.3, kind
        # each first action heads toward its own goal
        for goal, action in zip(goals, firsts):
            direction = goal["proprio"][:3] - start["proprio"][:3]
            assert np.dot(direction, action[:3]) > 0
    blind = make_planner(PlannerConfig(kind="random"))
    firsts = []
    for goal in goals:
        blind.reset(ObservationStack.repeat(goal, 1), seed=11)
        firsts.append(blind.act(ObservationStack.repeat(start, 1)))
    assert plan_diversity(firsts) == 0.0  # a goal-blind planner: the probe reports it


def test_bad_planner_model_combinations_name_the_field():
    one_level = KinematicDouble(REACH, levels=1)
    with pytest.raises(ValueError, match="planner.kind='hierarchical'.*levels=1"):
        make_planner(PlannerConfig(kind="hierarchical"), one_level)
    with pytest.raises(ValueError, match="planner.kind='flat'.*checkpoint"):
        make_planner(PlannerConfig(kind="flat"), None)
    with pytest.raises(ValueError, match="planner.kind='mpc'.*env"):
        make_planner(PlannerConfig(kind="mpc"))
    # a one-level model plans flat with its level-1 goal latent as the token
    flat = make_planner(PlannerConfig(kind="flat"), one_level)
    env = make_env(REACH)
    env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 9))
    flat.reset(_goal_stack(env, 2), seed=0)
    flat.act(_goal_stack(env, 2))
    assert model_token_is_goal(one_level, flat)


def model_token_is_goal(model, planner):
    return all(torch.equal(t, planner.goals_z1.expand_as(t)) for t in model.calls["rollout_subgoal"])


def test_analytical_kinematics_match_the_simulator_exactly():
    env = make_env(REACH)
    env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 10))
    model = TabletopModel(env.dynamics_summary(), PlannerConfig().mpc)
    actions = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (1, 30, 4)).astype(np.float32))
    start = torch.tensor(env.sim_state()["ee_pos"], dtype=torch.float32)
    predicted, _ = model.rollout(start, None, actions)
    for t in range(30):
        env.step(actions[0, t].numpy())
        np.testing.assert_allclose(predicted[0, t].numpy(), env.sim_state()["ee_pos"], atol=1e-5)


def test_contact_model_pushes_the_block_along_the_motion():
    env = make_env(PUSH)
    env.reset(seed=0)
    model = TabletopModel(env.dynamics_summary(), PlannerConfig().mpc)
    block = torch.tensor([0.0, 0.0, 0.025])
    ee = torch.tensor([-0.08, 0.0, 0.025])
    push_right = torch.zeros(1, 6, 4)
    push_right[..., 0] = 1.0
    _, blocks = model.rollout(ee, block, push_right)
    assert blocks[0, -1, 0] > 0.02 and blocks[0, -1, 1].abs() < 1e-6  # moved right, not sideways
    _, above = model.rollout(torch.tensor([-0.08, 0.0, 0.15]), block, push_right)
    assert torch.equal(above[0, -1], block)  # passing above the block does not touch it


def test_manual_mpc_reaches_the_reach_target_on_a_fixed_seed():
    env = make_env(REACH)
    planner = make_planner(PlannerConfig(kind="mpc"), env=REACH)
    assert isinstance(planner, ManualMPC) and planner.reads_state
    log = run_episode(env, planner, seed=trajectory_seed(TUNING_DATA_SEED, 0))
    assert log.successes[-1] and log.distances[-1] < 0.02


def test_manual_mpc_pushes_the_block_into_the_goal_on_a_fixed_seed():
    env = make_env(PUSH)
    planner = make_planner(PlannerConfig(kind="mpc"), env=PUSH)
    log = run_episode(env, planner, seed=trajectory_seed(TUNING_DATA_SEED, 1))
    assert log.distances[0] > 0.1 and log.successes[-1]


def test_oracle_plans_with_the_true_simulator_and_is_labelled_an_upper_bound():
    small = PlannerConfig(kind="oracle", mpc={"cem": CEMConfig(samples=16, elites=4, iterations=2, horizon=5)})
    planner = make_planner(small, env=REACH)
    assert isinstance(planner, OraclePlanner) and planner.reads_state and planner.upper_bound
    env = make_env(REACH.model_copy(update={"episode_steps": 30}))
    log = run_episode(env, planner, seed=trajectory_seed(TUNING_DATA_SEED, 0))
    assert log.successes[-1]


def _proposal_planner(weight, start=True):
    from tests.core.planning_double import ProposalDouble

    model = ProposalDouble(REACH, levels=2)
    cfg = PlannerConfig(kind="flat", cem=CEMConfig(proposal_start=start),
                        objective=ObjectiveConfig(proposal_weight=weight, action_penalty=0.0))
    planner = make_planner(cfg, model)
    env = make_env(REACH)
    obs, _ = env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 1))
    planner.reset(_goal_stack(env, model.frame_stack), seed=0)
    history = FrameBuffer(model.frame_stack)
    history.reset(obs)
    return planner, model, history.stack()


def test_a_heavy_proposal_weight_makes_cem_follow_the_proposal():
    """Score = energy - lambda_pi * ||a - pi||^2: with lambda_pi large the plan is the proposal's +-x move,
    whatever the energy prefers; with 0 and no proposal start, CEM plans by the energy alone."""
    planner, model, history = _proposal_planner(weight=100.0)
    sign = float(torch.sign(planner.goal_tokens[0, 0]))
    action = planner.act(history)
    proposal = np.array([sign, 0.0, 0.0])
    alone, _, _ = _proposal_planner(weight=0.0, start=False)
    free = alone.act(history)
    # CEM returns its best sample, not its mean: near the proposal, not on it
    assert action[0] * sign > 0.5
    assert np.abs(action[:3] - proposal).sum() < 0.5 * np.abs(free[:3] - proposal).sum()


def test_the_proposal_prior_is_evaluated_at_each_candidates_predicted_states():
    planner, model, history = _proposal_planner(weight=1.0)
    score = planner.scorer([history])
    actions = torch.zeros(5, planner.cfg.cem.horizon, 4)
    actions[:, :, 1] = 1.0  # full speed along +y
    model.calls["proposal_states"] = []
    score(actions[None])
    (states,) = model.calls["proposal_states"]
    z1 = model.encode(history.batch())
    expected = torch.cat([z1.expand(5, -1)[:, None], model.rollout(z1.expand(5, -1), actions, None)[:, :-1]], 1)
    assert torch.allclose(states, expected)  # z_t, then the candidate's own predictions z_{t+1} ... z_{t+H-1}


def test_the_proposal_planner_acts_the_proposal_toward_the_final_goal_without_planning():
    """planner.kind='proposal': the proposal's own action, exactly (no CEM sample), asked once at the encoded
    latent with the flat planner's token; nothing is rolled out."""
    from tests.core.planning_double import ProposalDouble

    model = ProposalDouble(REACH, levels=2)
    planner = make_planner(PlannerConfig(kind="proposal"), model)
    env = make_env(REACH)
    obs, _ = env.reset(seed=trajectory_seed(TUNING_DATA_SEED, 1))
    planner.reset(_goal_stack(env, model.frame_stack), seed=0)
    history = ObservationStack.repeat(obs, model.frame_stack)
    model.calls["proposal_states"], model.calls["proposal_tokens"] = [], []
    model.calls["rollout_subgoal"] = []
    action = planner.act(history)
    goal_token = model.lift(planner.goals_z1, 2, target=True)
    sign = float(torch.sign(goal_token[0, 0]))
    assert np.array_equal(action, np.array([sign, 0.0, 0.0, 0.0], dtype=np.float32))
    (states,), (token,) = model.calls["proposal_states"], model.calls["proposal_tokens"]
    assert torch.equal(states, model.encode(history.batch()))
    assert torch.equal(token, goal_token)  # the flat planner's token: the final goal, lifted by the target lifts
    assert model.calls["rollout_subgoal"] == []  # no candidate was rolled out
    assert planner.name == "proposal" and not planner.reads_state


def test_the_proposal_planner_refuses_a_model_without_a_proposal():
    with pytest.raises(ValueError, match="planner.kind='proposal'.*action proposal"):
        make_planner(PlannerConfig(kind="proposal"), KinematicDouble(REACH, levels=2))


def test_level2_cem_plans_the_known_best_macro_action_around_a_wall():
    """The double's level 2 knows the wall task's wall exactly. From just left of the door toward the point across
    the wall, going straight is stopped by the wall: the best plan first moves toward the door (+x), then through
    it. Level-2 planning finds that and hands level 1 its first state; Eq. 7's double points straight at the goal."""
    wall = EnvConfig(task="wall", obs_mode="state")
    here = torch.tensor([[0.07, -0.06, 0.1]]) * 10.0  # latent units: metres x SCALE; the door's lane starts at 0.11
    goal = torch.tensor([[0.07, 0.10, 0.1]]) * 10.0
    cfg = PlannerConfig.model_validate({"kind": "hierarchical", "level2": "plan", "level2_plan": {"cem": {"horizon": 4}}})
    arrived = 0
    for seed in range(5):
        model = MacroDouble(wall)
        planner = HierarchicalPlanner(cfg, model)
        planner.level2.reset(seed=seed)
        subgoal = model.unlift(planner.level2.plan(model.lift(here, 2), model.lift(goal, 2)), 2)
        assert (subgoal - here)[0, 0] > 0.15  # the first macro-action heads for the door: 1.5 cm or more in +x
        plan = model.encode_macro_actions(planner.level2.held(planner.level2.cem.final_mean[None]))
        path = model.unlift(model.macro_rollout(model.lift(here, 2), plan), 2)[0]
        assert model.calls["macro_rollout"][0] == (256, 4, 3)  # the CEM's candidates, batched
        arrived += bool((path[-1] - goal[0]).norm() < 0.15 and (path[:, 1] > 0).any())  # through the door, there
    assert arrived >= 4
    predicted = model.unlift(model.propose_subgoal(model.lift(here, 2), model.lift(goal, 2)), 2)
    assert (predicted - here)[0, 1] > 0.9 * model.step * 4 and abs((predicted - here)[0, 0]) < 1e-6  # at the wall


def test_level2_plan_needs_macro_actions():
    model = KinematicDouble(REACH, levels=2)  # no macro-actions
    assert HierarchicalPlanner(PlannerConfig(kind="hierarchical"), model).level2 is None  # the default: Eq. 7
    with pytest.raises(ValueError, match="planner.level2='plan'.*model.macro_action_dim"):
        HierarchicalPlanner(PlannerConfig(kind="hierarchical", level2="plan"), model)
    assert HierarchicalPlanner(PlannerConfig(kind="hierarchical", level2="plan"), MacroDouble(REACH)).level2 is not None
