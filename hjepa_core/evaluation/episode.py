"""One closed-loop episode: observe, plan, act, repeat (paper §IV-E: only the first action is executed).

Two kinds of planner, two code paths, chosen by type:

- an `ObservationPlanner` (flat, hierarchical, proposal, random) is reset with the goal observation and then sees
  only `ObservationStack`s of the last k observations. It is never handed the env, and this loop never
  calls `env.sim_state()` for it, so a learned planner cannot read simulator state.
- a `StatePlanner` (manual MPC, oracle: baselines) is handed `env.sim_state()` every step; the evaluation
  report marks those runs `reads_state`.

The frame buffer holds the last k observations; at reset it is filled by repeating the first one.

`run_batch` plays several episodes in lockstep, one env each: every step plans all live episodes in one call
(`act_batch` / `act_on_states`, one seeded random stream per episode) and steps their envs; a finished
episode drops out of the batch. Its logs are those `run_episode` gives each episode alone (up to the rounding
of batched matrix products), with the same two code paths.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hjepa_core.planning.observations import ObservationStack

Observation = Mapping[str, np.ndarray]


@runtime_checkable
class ObservationPlanner(Protocol):
    """Sees observations only (learned planners and the random floor)."""

    name: str
    reads_state: bool  # always False
    frame_stack: int

    def reset(self, goal: ObservationStack, seed: int) -> None: ...

    def act(self, history: ObservationStack) -> np.ndarray: ...


@runtime_checkable
class StatePlanner(Protocol):
    """Reads simulator state every step (baselines only)."""

    name: str
    reads_state: bool  # always True

    def reset(self, seed: int) -> None: ...

    def act_on_state(self, sim_state: Mapping[str, np.ndarray]) -> np.ndarray: ...


class FrameBuffer:
    """The last k observations, oldest first; padded at reset by repeating the first observation."""

    def __init__(self, k: int) -> None:
        if k < 1:
            raise ValueError(f"frame_stack must be >= 1, got {k}")
        self.k = k
        self.frames: deque[Observation] = deque(maxlen=k)

    def reset(self, first: Observation) -> None:
        self.frames.clear()
        self.frames.extend([first] * self.k)

    def push(self, obs: Observation) -> None:
        self.frames.append(obs)

    def stack(self) -> ObservationStack:
        return ObservationStack.from_frames(list(self.frames))


@dataclass
class EpisodeLog:
    """What one episode leaves behind; metrics and media are computed from it."""

    seed: int
    distances: list[float] = field(default_factory=list)  # info['distance'] after each step
    successes: list[bool] = field(default_factory=list)  # info['success'] after each step
    plan_ms: list[float] = field(default_factory=list)  # planning time of each action
    actions: list[np.ndarray] = field(default_factory=list)
    observations: list[Observation] = field(default_factory=list)  # o_0 ... o_T, when recorded
    goal: Observation | None = None  # the goal observation, when recorded
    frames: list[np.ndarray] = field(default_factory=list)  # the camera's frame at o_0 ... o_T, for media only
    goal_frame: np.ndarray | None = None  # the camera's frame of the goal configuration, for media only
    subgoals: list[Any] = field(default_factory=list)  # level-2 sub-goal latent per step, when the planner has one
    reads_state: bool = False

    @property
    def steps(self) -> int:
        return len(self.distances)


def run_episode(
    env: Any, planner: ObservationPlanner | StatePlanner, seed: int, record: bool = False, media: bool = False
) -> EpisodeLog:
    """Reset `env` with `seed`, run it to the end with `planner`; `record` keeps the observations (for
    metrics and media), `media` the camera's frames: the pixel observations, or rendered in state mode
    outside the planner's timing and never shown to it."""
    obs, _ = env.reset(seed=seed)
    log = EpisodeLog(seed=seed, reads_state=bool(planner.reads_state))
    if isinstance(planner, StatePlanner) and planner.reads_state:
        planner.reset(seed)
        step_fn = lambda: (planner.act_on_state(env.sim_state()), None)  # noqa: E731 (the baseline path)
        buffer = None
    elif isinstance(planner, ObservationPlanner) and not planner.reads_state:
        goal = env.goal_observation()
        planner.reset(ObservationStack.repeat(goal, planner.frame_stack), seed)
        buffer = FrameBuffer(planner.frame_stack)
        buffer.reset(obs)
        step_fn = lambda: observed_step(planner, buffer.stack())  # noqa: E731 (observations only)
    else:
        raise TypeError(f"{type(planner).__name__} is neither an ObservationPlanner nor a StatePlanner")
    if record:
        log.observations.append(obs)
        log.goal = env.goal_observation()
    if media:
        log.frames.append(camera_frame(env, obs))
        log.goal_frame = env.goal_frame()
    done = False
    while not done:
        start = time.perf_counter()
        action, subgoal = step_fn()
        action = np.asarray(action, dtype=np.float32)
        log.plan_ms.append(1000.0 * (time.perf_counter() - start))
        obs, _, terminated, truncated, info = env.step(action)
        if buffer is not None:
            buffer.push(obs)
        log.actions.append(action)
        log.distances.append(float(info["distance"]))
        log.successes.append(bool(info["success"]))
        if record:
            log.observations.append(obs)
            log.subgoals.append(None if subgoal is None else subgoal.detach().cpu().numpy().reshape(-1))
        if media:
            log.frames.append(camera_frame(env, obs))
        done = bool(terminated or truncated)
    return log


def observed_step(planner: ObservationPlanner, history: ObservationStack) -> tuple[np.ndarray, Any]:
    """(action, the level-2 sub-goal behind it | None): learned planners return theirs (`step`), others have none."""
    if hasattr(planner, "step"):
        step = planner.step(history)
        return step.action, step.subgoal
    return planner.act(history), None


def observed_batch_step(planner: Any, histories: list[ObservationStack], rows: list[int]) -> tuple[np.ndarray, Any]:
    """`observed_step` for the batch's live `rows`: (actions [R, A], sub-goals [R, D2] | None)."""
    if hasattr(planner, "step_batch"):
        step = planner.step_batch(histories, rows)
        return step.action, step.subgoal
    return planner.act_batch(histories, rows), None


def supports_batch(planner: Any) -> bool:
    """Whether `run_batch` can play this planner (the oracle, whose candidates run in a simulator copy, cannot)."""
    return hasattr(planner, "act_batch" if not planner.reads_state else "act_on_states")


def run_batch(envs: Sequence[Any], planner: Any, seeds: Sequence[int], record: Sequence[bool], media: Sequence[bool]) -> list[EpisodeLog]:
    """Episode b on `envs[b]` reset with `seeds[b]` (as `run_episode(envs[b], planner, seeds[b], record[b],
    media[b])`), all of them played in lockstep; the logs in the order of `seeds`."""
    observations = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
    logs = [EpisodeLog(seed=seed, reads_state=bool(planner.reads_state)) for seed in seeds]
    if planner.reads_state:
        planner.reset_batch(list(seeds))
        buffers = None
        plan = lambda rows: (planner.act_on_states([envs[b].sim_state() for b in rows], rows), None)  # noqa: E731 (baselines)
    else:
        goals = [ObservationStack.repeat(env.goal_observation(), planner.frame_stack) for env in envs]
        planner.reset_batch(goals, list(seeds))
        buffers = [FrameBuffer(planner.frame_stack) for _ in envs]
        for buffer, obs in zip(buffers, observations):
            buffer.reset(obs)
        plan = lambda rows: observed_batch_step(planner, [buffers[b].stack() for b in rows], rows)  # noqa: E731 (observations only)
    for b, (env, obs) in enumerate(zip(envs, observations)):
        if record[b]:
            logs[b].observations.append(obs)
            logs[b].goal = env.goal_observation()
        if media[b]:
            logs[b].frames.append(camera_frame(env, obs))
            logs[b].goal_frame = env.goal_frame()
    live = list(range(len(envs)))
    while live:
        start = time.perf_counter()
        actions, subgoals = plan(live)
        actions = np.asarray(actions, dtype=np.float32)
        per_action_ms = 1000.0 * (time.perf_counter() - start) / len(live)  # the batch's planning time, shared
        still = []
        for j, b in enumerate(live):
            obs, _, terminated, truncated, info = envs[b].step(actions[j])
            log = logs[b]
            if buffers is not None:
                buffers[b].push(obs)
            log.plan_ms.append(per_action_ms)
            log.actions.append(actions[j])
            log.distances.append(float(info["distance"]))
            log.successes.append(bool(info["success"]))
            if record[b]:
                log.observations.append(obs)
                log.subgoals.append(None if subgoals is None else subgoals[j].detach().cpu().numpy().reshape(-1))
            if media[b]:
                log.frames.append(camera_frame(envs[b], obs))
            if not (terminated or truncated):
                still.append(b)
        live = still
    return logs


def camera_frame(env: Any, obs: Observation) -> np.ndarray:
    """The frame a GIF shows for `obs`: its pixels, or in state mode the camera's render of the same state."""
    return obs["pixels"] if "pixels" in obs else env.render()
