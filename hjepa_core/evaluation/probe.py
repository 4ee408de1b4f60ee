"""The energy-landscape probe: does a learned planner's energy rank action sequences like their true outcome?

A DIAGNOSTIC THAT READS SIMULATOR STATE. It copies and restores the simulator to learn where each candidate
really leads, and it is reachable only from evaluation and training reports, never from a planner: a planner
gets a history and a goal observation (`hjepa_core.evaluation.episode`), and nothing here is handed to one.

A probe state is a reset on a validation seed (`hjepa_core.configs.seeds.validation_seed`) followed by a
warm-up, so that the history moves as it does mid-episode. On Push the warm-up is the scripted expert by
default (`ProbeConfig.warmup`): from a random pose almost no constant direction touches the block, every
outcome is the same and nothing can be ranked. In each probe state:

- candidates: the 26 constant directions of {-1, 0, 1}^3 minus 0, at unit norm, gripper still, over the
  planner's horizon H;
- energy: minus the planner's own Eq. 14 score of each candidate (`LatentPlanner.scorer`), from the
  observed history toward the goal observation;
- outcome: the task distance (`env.distance()`) after running the candidate in the restored simulator.

Figures (medians and shares over the probe states):

- `probe_rank_corr`: Spearman correlation between energy and outcome (1: the energy orders candidates
  exactly as the outcome does; 0: no relation);
- `probe_best_improves`: share of states where the lowest-energy candidate ends at least
  `improve_margin_m` closer than the start;
- `probe_best_regret_m`: mean true distance of the lowest-energy candidate minus the best candidate's;
- `probe_static_corr_moving` / `probe_static_corr_still`: Spearman correlation between the latent distance
  to the goal (the objective's distance) of each candidate's end observation and its true distance, with
  the history as observed (moving) or as a still stack of the last frame at zero velocity (how a goal looks);
- `probe_subgoal_toward_goal` (models with levels >= 2): share of states where level 2's sub-goal (the
  hierarchical planner's own, planned or predicted by `planner.level2`; Eq. 7's for the flat planner)
  lies toward the goal: among the candidates' true observations K steps on, the one whose level-2 latent
  is nearest the proposal ends closer to the goal than the start;
- `probe_subgoal_expert_rank` (models with levels >= 2): how well the proposal agrees with the task's
  scripted expert from the same state: the share of candidates whose level-2 latent K steps on lies
  farther from the proposal than the expert's does (1: the proposal is nearer the expert's state than
  any constant direction; 0.5: no better than a random direction). On Push the right next step often
  moves the pusher away from the goal (to get behind the block), so `toward_goal` can punish a good
  proposal; this figure does not;
- `probe_subgoal_ratio` (levels >= 2): the proposal's distance to the expert's level-2 latent K steps
  on, over the current latent's distance to it (1: no better than proposing to stay put; 0: exact);
- `probe_l2_rank_corr`, `probe_l2_best_improves`, `probe_l2_best_regret_m` (models with latent
  macro-actions, whatever `planner.level2`): the same questions for level 2's planning energy and whole plans of H macro-
  actions (H·K steps, the level-2 CEM's horizon): the noiseless scripted expert toward the episode's target
  and toward targets moved elsewhere (on Push the goal rotated about the block), and the 26 constant
  directions, each scored by the level-2 energy of its own chunks (`Level2Planner.chunk_energy`) and run in
  the restored simulator for its outcome;
- `probe_l2_plan_distance_m`, `probe_l2_plan_misjudged` (the same models): what level 2's own search makes of
  that energy. In each state the level-2 CEM plans once afresh (`Level2Planner.best_plan`) and its best plan,
  each macro-action's primitive action held for K steps, runs in the restored simulator: the mean distance at
  its end, and the share of states where the level-2 model misjudges it: its predicted rollout scores it no
  worse than the expert's plan toward the episode's target, while the true outcomes (the observations after
  each macro-action, encoded as goals are and scored by the same energy) score it worse. There the model is
  wrong, not the search; a faithful model misjudges nothing whatever its energy's shape;
- `probe_contact` (Push): does the world model know that a push moves the block? From states where the
  noiseless expert has just started to push, the level-1 rollout of the expert's next H actions is
  compared with the encoded true outcome and with the same outcome but the block left where it was
  (the share of states where the prediction is nearer the true one; 0.5: it cannot tell them apart).
  An energy built on rollouts that miss contact cannot rank pushes, whatever its goal.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from scipy.stats import spearmanr

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.evaluation import ProbeConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.configs.policy import OUNoiseConfig
from hjepa_core.configs.seeds import validation_seed
from hjepa_core.envs import make_env
from hjepa_core.envs.tabletop import PROPRIO_LAYOUT
from hjepa_core.evaluation.episode import FrameBuffer
from hjepa_core.planning import make_planner
from hjepa_core.planning.latent import model_device, per_row
from hjepa_core.planning.level2 import Level2Planner
from hjepa_core.planning.objective import latent_distance, level2_score
from hjepa_core.planning.observations import ObservationStack
from hjepa_core.policies import make_policy

GRIPPER_STILL = 0.0
# level2_landscape's alternative targets: Push rotates the goal about the block, the others move the target
ALTERNATIVE_ANGLES_DEG = (20, -20, 45, -45, 90, -90, 135, -135, 180)
ALTERNATIVE_RADII_M = (0.06, 0.12, 0.24)
ALTERNATIVE_DIRECTIONS = 8


def direction_candidates(horizon: int, action_dim: int) -> torch.Tensor:
    """The 26 unit directions of {-1, 0, 1}^3 minus 0, held for `horizon` steps: [26, H, A]."""
    directions = [d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)]
    moves = torch.tensor(directions) / torch.tensor(directions).norm(dim=-1, keepdim=True)
    actions = torch.full((len(directions), action_dim), GRIPPER_STILL)
    actions[:, :3] = moves
    return actions[:, None].expand(-1, horizon, -1).contiguous()


def warmup_steps(env_cfg: EnvConfig, cfg: ProbeConfig) -> int:
    return cfg.push_warmup_steps if env_cfg.task == "push" else cfg.warmup_steps


def warmup_policy(env: Any, cfg: ProbeConfig, rng: np.random.Generator) -> Callable[[], np.ndarray]:
    """The warm-up's actions (ProbeConfig.warmup): one random direction held, or the task's scripted expert."""
    kind = cfg.warmup if cfg.warmup != "auto" else ("expert" if env.cfg.task == "push" else "random")
    if kind == "expert":
        expert = make_policy("scripted", env, rng)
        expert.reset()
        return lambda: expert.act()
    direction = np.append(rng.uniform(-1.0, 1.0, 3), GRIPPER_STILL).astype(np.float32)
    return lambda: direction


def probe_state(env: Any, cfg: ProbeConfig, index: int, k: int) -> tuple[int, FrameBuffer]:
    """Probe state `index` (module docstring): `env` reset on its validation seed and warmed up; (the seed, the
    history of its last k observations)."""
    seed = validation_seed(cfg.first_state + index)
    obs, _ = env.reset(seed=seed)
    buffer = FrameBuffer(k)
    buffer.reset(obs)
    warmup = warmup_policy(env, cfg, np.random.default_rng(seed))
    for _ in range(warmup_steps(env.cfg, cfg)):
        buffer.push(env.step(warmup())[0])
    return seed, buffer


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rho; 0 where either side is constant (no ranking to compare)."""
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        return 0.0
    return float(spearmanr(x, y).statistic)


def simulate(env: Any, start: dict, frames: list, actions: np.ndarray, record_at: int) -> dict[str, Any]:
    """Run one candidate from the saved state `start` (history `frames`): the final distance and history
    stack, and the distance and history stack after step `record_at` (0-based)."""
    env.set_sim_state(start)
    buffer = FrameBuffer(len(frames))
    buffer.frames.extend(frames)
    run: dict[str, Any] = {}
    for t, action in enumerate(actions):
        obs, _, _, _, _ = env.step(action)
        buffer.push(obs)
        if t == record_at:
            run.update(record_distance=env.distance(), record_stack=buffer.stack())
    return {**run, "distance": env.distance(), "stack": buffer.stack()}


def simulate_macro(env: Any, start: dict, frames: list, chunks: np.ndarray) -> dict[str, Any]:
    """Run a plan of macro-actions, chunks of K actions [H, K, A], from the saved state `start`: the history
    stack after each macro-action and the final distance."""
    env.set_sim_state(start)
    buffer = FrameBuffer(len(frames))
    buffer.frames.extend(frames)
    stacks = []
    for chunk in chunks:
        for action in chunk:
            buffer.push(env.step(action)[0])
        stacks.append(buffer.stack())
    return {"stacks": stacks, "distance": env.distance()}


def expert_stack(env: Any, start: dict, frames: list, steps: int, rng: np.random.Generator) -> ObservationStack:
    """The history stack after the task's scripted expert (without noise) acts `steps` steps from `start`."""
    env.set_sim_state(start)
    expert = make_policy("scripted", env, rng, noise=OUNoiseConfig(sigma=0.0))
    expert.reset()
    buffer = FrameBuffer(len(frames))
    buffer.frames.extend(frames)
    for _ in range(steps):
        obs, _, _, _, _ = env.step(expert.act())
        buffer.push(obs)
    return buffer.stack()


@torch.inference_mode()
def encode_stacks(model: Any, stacks: list[ObservationStack], level: int = 1) -> torch.Tensor:
    """Target-encoder latents (how goals are embedded) of observation stacks, lifted to `level`: [N, D]."""
    device = model_device(model)
    batch = {key: torch.cat([s.batch(device)[key] for s in stacks]) for key in stacks[0].arrays}
    z1 = model.encode_goal(batch)
    return model.lift(z1, level, target=True) if level > 1 else z1


@torch.inference_mode()
def energy_landscape(planner: Any, env_cfg: EnvConfig, cfg: ProbeConfig, level2: bool = True) -> dict[str, float]:
    """The probe's figures (module docstring) for a learned planner on the task of `env_cfg`; `level2=False`
    leaves out the `probe_l2_*` figures.

    The simulator's part runs state after state; the planner's part once for all states, as a batch of
    episodes (`LatentPlanner.reset_batch`: each state's energy and sub-goal as it would be planned alone)."""
    model = planner.model
    horizon, k = planner.cfg.cem.horizon, model.frame_stack
    candidates = direction_candidates(horizon, model.action_dim).to(planner.device)
    actions_np = candidates.cpu().numpy()
    stride = model.strides[0] if getattr(model, "levels", 1) >= 2 else None
    distance_kind = planner.cfg.objective.distance
    env = make_env(env_cfg)
    seeds, goals, histories, start_distances, all_runs, experts = [], [], [], [], [], []
    try:
        for i in range(cfg.states):
            seed, buffer = probe_state(env, cfg, i, k)
            seeds.append(seed)
            goals.append(ObservationStack.repeat(env.goal_observation(), k))
            histories.append(buffer.stack())
            start, frames = env.sim_state(), list(buffer.frames)
            start_distances.append(env.distance())
            all_runs.append([simulate(env, start, frames, a, min(stride or 1, horizon) - 1) for a in actions_np])
            if stride is not None:
                experts.append(expert_stack(env, start, frames, min(stride, horizon), np.random.default_rng(seed)))
    finally:
        env.close()

    rows = list(range(cfg.states))
    planner.reset_batch(goals, seeds)
    score = planner.scorer(histories, rows)
    energies = (-score(candidates.expand(len(rows), *candidates.shape))).cpu().numpy()
    proposals = level2_subgoals(planner, histories, rows) if stride is not None else None
    rank, improves, regret, moving, still, toward, expert_rank, expert_ratio = [], [], [], [], [], [], [], []
    for i, (energy, runs, start_distance) in enumerate(zip(energies, all_runs, start_distances)):
        outcome = np.array([r["distance"] for r in runs])
        best = int(energy.argmin())
        rank.append(rank_correlation(energy, outcome))
        improves.append(float(outcome[best] <= start_distance - cfg.improve_margin_m))
        regret.append(float(outcome[best] - outcome.min()))

        goal_z = planner.goals_z1[i : i + 1]
        finals = [r["stack"] for r in runs]
        moving_z = encode_stacks(model, finals)
        still_z = encode_stacks(model, [ObservationStack.repeat(at_rest(s), k) for s in finals])
        moving.append(rank_correlation(latent_distance(moving_z, goal_z, distance_kind).cpu().numpy(), outcome))
        still.append(rank_correlation(latent_distance(still_z, goal_z, distance_kind).cpu().numpy(), outcome))

        if proposals is not None:
            proposal = proposals[i : i + 1]
            bank = encode_stacks(model, [r["record_stack"] for r in runs], level=2)
            gaps = latent_distance(bank, proposal, distance_kind)
            toward.append(float(runs[int(gaps.argmin())]["record_distance"] < start_distance))
            expert_z = encode_stacks(model, [experts[i]], level=2)
            expert_gap = latent_distance(expert_z, proposal, distance_kind)
            expert_rank.append(float((gaps > expert_gap).float().mean()))
            stay_gap = latent_distance(encode_stacks(model, [histories[i]], level=2), expert_z, distance_kind)
            expert_ratio.append(float(expert_gap / stay_gap.clamp_min(1e-9)))
    figures = {
        "probe_rank_corr": float(np.median(rank)),
        "probe_best_improves": float(np.mean(improves)),
        "probe_best_regret_m": float(np.mean(regret)),
        "probe_static_corr_moving": float(np.median(moving)),
        "probe_static_corr_still": float(np.median(still)),
        "probe_states": float(cfg.states),
    }
    if toward:
        figures["probe_subgoal_toward_goal"] = float(np.mean(toward))
        figures["probe_subgoal_expert_rank"] = float(np.mean(expert_rank))
        figures["probe_subgoal_ratio"] = float(np.median(expert_ratio))
    if level2 and stride is not None and getattr(model, "has_macro_actions", False):
        figures.update(level2_landscape(planner, env_cfg, cfg))
    contact = contact_fidelity(planner, env_cfg, cfg) if env_cfg.task == "push" else None
    if contact is not None:  # None: no push started within the allowed steps in any state
        figures["probe_contact"] = contact
    return figures


def level2_subgoals(planner: Any, histories: list[ObservationStack], rows: list[int]) -> torch.Tensor:
    """The level-2 sub-goal the planner hands level 1 from each history [R, D2] (after the batch's energy, so a
    planned one is the next plan of each state's level-2 CEM): the hierarchical planner's own (planned or
    predicted, `planner.level2`), else the model's Eq. 7 prediction toward the goal."""
    model = planner.model
    z1 = planner.encode(histories)
    if hasattr(planner, "subgoals"):
        return planner.subgoals(z1, rows)[0]
    goals = planner.goals_z1[rows]
    return per_row(lambda z, g: model.propose_subgoal(model.lift(z, 2), model.lift(g, 2, target=True), level=2), z1, goals)


def alternative_targets(start: dict, task: str) -> list[np.ndarray]:
    """Targets other than the episode's, for the expert to head to in `level2_landscape`: on Push the goal
    rotated about the block (and at half the distance), elsewhere the target moved around itself."""
    target = start["target_pos"]
    targets = []
    if task == "push":
        block = start["block_pos"][:2]
        for angle in np.deg2rad(ALTERNATIVE_ANGLES_DEG):
            rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
            for scale in (1.0, 0.5):
                moved = target.copy()
                moved[:2] = block + scale * rotation @ (target[:2] - block)
                targets.append(moved)
    else:
        for radius in ALTERNATIVE_RADII_M:
            for angle in np.linspace(0.0, 2 * np.pi, ALTERNATIVE_DIRECTIONS, endpoint=False):
                moved = target.copy()
                moved[:2] += radius * np.array([np.cos(angle), np.sin(angle)])
                targets.append(moved)
    return targets


def plan_candidates(env: Any, start: dict, steps: int, rng_seed: int, action_dim: int) -> np.ndarray:
    """Whole plans of `steps` actions from `start` [N, steps, A]: the noiseless scripted expert toward the
    episode's target and toward `alternative_targets` (each, as a diagnostic, by telling the expert's copy of
    the simulator another target), and the 26 constant directions held throughout."""
    plans = []
    for target in [start["target_pos"], *alternative_targets(start, env.cfg.task)]:
        low, high = np.array(env.cfg.workspace_low), np.array(env.cfg.workspace_high)
        env.set_sim_state({**start, "target_pos": np.clip(target, low, high)})
        expert = make_policy("scripted", env, np.random.default_rng(rng_seed), noise=OUNoiseConfig(sigma=0.0))
        expert.reset()
        actions = []
        for _ in range(steps):
            actions.append(expert.act())
            env.step(actions[-1])
        plans.append(np.array(actions))
    directions = direction_candidates(steps, action_dim).numpy()
    return np.concatenate([np.stack(plans), directions]).astype(np.float32)


@torch.inference_mode()
def level2_landscape(planner: Any, env_cfg: EnvConfig, cfg: ProbeConfig) -> dict[str, float]:
    """`probe_l2_*` (module docstring): how level 2's planning energy ranks whole plans (the planner's own
    level-2 CEM's energy, or with `planner.level2: predict` the one it would plan with)."""
    model, k = planner.model, planner.model.frame_stack
    level2 = getattr(planner, "level2", None) or Level2Planner(planner.cfg.level2_plan, planner.cfg.objective, model, planner.device)
    stride, horizon = model.strides[0], level2.cfg.cem.horizon
    env = make_env(env_cfg)
    rank, improves, regret, searched, misjudged = [], [], [], [], []
    try:
        for i in range(cfg.states):
            seed, buffer = probe_state(env, cfg, i, k)
            start, start_distance, frames = env.sim_state(), env.distance(), list(buffer.frames)
            planner.reset(ObservationStack.repeat(env.goal_observation(), k), seed)
            plans = plan_candidates(env, start, horizon * stride, seed, model.action_dim)
            outcome = np.array([simulate(env, start, frames, plan, 0)["distance"] for plan in plans])
            z2 = model.lift(model.encode(buffer.stack().batch(planner.device)), 2)
            goal2 = model.lift(planner.goals_z1, 2, target=True)
            chunks = torch.as_tensor(plans, device=planner.device).view(len(plans), horizon, stride, -1)
            energy = level2.chunk_energy(z2, goal2, chunks).cpu().numpy()
            best = int(energy.argmin())
            rank.append(rank_correlation(energy, outcome))
            improves.append(float(outcome[best] <= start_distance - cfg.improve_margin_m))
            regret.append(float(outcome[best] - outcome.min()))

            level2.reset(seed)  # the search's own plan, from a fresh start as at an episode's first step
            found = level2.held(level2.best_plan(z2, goal2)[None])
            found_energy = float(level2.chunk_energy(z2, goal2, found)[0])
            found_runs = simulate_macro(env, start, frames, found[0].cpu().numpy())
            searched.append(found_runs["distance"])
            # plans[0] is the expert's toward the episode's target (`plan_candidates`)
            expert_runs = simulate_macro(env, start, frames, plans[0].reshape(horizon, stride, -1))
            true_found, true_expert = (
                float(-level2_score(encode_stacks(model, runs["stacks"], level=2)[None], goal2, level2.cfg, level2.objective))
                for runs in (found_runs, expert_runs))
            misjudged.append(float(found_energy <= energy[0] and true_found > true_expert))
    finally:
        env.close()
    return {
        "probe_l2_rank_corr": float(np.median(rank)),
        "probe_l2_best_improves": float(np.mean(improves)),
        "probe_l2_best_regret_m": float(np.mean(regret)),
        "probe_l2_plan_distance_m": float(np.mean(searched)),
        "probe_l2_plan_misjudged": float(np.mean(misjudged)),
    }


@torch.inference_mode()
def contact_fidelity(planner: Any, env_cfg: EnvConfig, cfg: ProbeConfig) -> float | None:
    """`probe_contact` (module docstring): the share of push states where the level-1 rollout of the
    expert's actions is nearer the encoded true outcome than the same outcome with the block unmoved."""
    model, horizon, k = planner.model, planner.cfg.cem.horizon, planner.model.frame_stack
    env = make_env(env_cfg)
    nearer = []
    try:
        for i in range(cfg.states):
            seed = validation_seed(cfg.first_state + i)
            obs, _ = env.reset(seed=seed)
            planner.reset(ObservationStack.repeat(env.goal_observation(), k), seed)
            expert = make_policy("scripted", env, np.random.default_rng(seed), noise=OUNoiseConfig(sigma=0.0))
            expert.reset()
            buffer = FrameBuffer(k)
            buffer.reset(obs)
            block_start = env.sim_state()["block_pos"]
            for _ in range(cfg.contact_max_steps):  # the expert's approach, until the block starts to move
                buffer.push(env.step(expert.act())[0])
                if np.linalg.norm(env.sim_state()["block_pos"] - block_start) > cfg.contact_onset_m:
                    break
            else:
                continue
            history, before = buffer.stack(), env.sim_state()
            actions = []
            for _ in range(horizon):
                actions.append(expert.act())
                buffer.push(env.step(actions[-1])[0])
            pushed = buffer.stack()
            unmoved = {**env.sim_state(), "block_pos": before["block_pos"], "block_quat": before["block_quat"]}
            env.set_sim_state(unmoved)
            buffer.frames[-1] = env.observe()
            outcomes = encode_stacks(model, [pushed, buffer.stack()])
            z1 = model.encode(history.batch(planner.device))
            token = planner.targets(z1).token
            plan = torch.as_tensor(np.array(actions), device=planner.device)[None]
            predicted = model.rollout(z1, plan, token)[:, -1]
            gaps = latent_distance(predicted, outcomes, planner.cfg.objective.distance)
            nearer.append(0.5 if gaps[0] == gaps[1] else float(gaps[0] < gaps[1]))  # a tie: cannot tell
    finally:
        env.close()
    return float(np.mean(nearer)) if nearer else None


def at_rest(stack: ObservationStack) -> dict[str, np.ndarray]:
    """The stack's last observation as it would look at rest, like a goal: end-effector velocity zeroed in
    proprio (and in the state vector, which starts with the proprio)."""
    still = {key: value[-1].copy() for key, value in stack.arrays.items()}
    for key in ("proprio", "state"):
        if key in still:
            still[key][PROPRIO_LAYOUT["ee_vel"]] = 0.0
    return still


def probe_model(model: Any, planner_cfg: PlannerConfig, env_cfg: EnvConfig, cfg: ProbeConfig,
                level2: bool = True) -> dict[str, float]:
    """The probe for the learned planner `planner_cfg.kind` built on `model` (flat or hierarchical: the planners
    that score an energy). The `probe_l2_*` figures depend on the model and the planner's level-2 settings, not
    on its kind: a caller that probes several kinds of one configuration asks for them once (`level2`)."""
    was_training = model.training
    model.eval()
    try:
        return energy_landscape(make_planner(planner_cfg, model, env_cfg), env_cfg, cfg, level2)
    finally:
        model.train(was_training)
