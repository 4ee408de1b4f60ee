"""Seed spaces. Training data and evaluation never share an episode seed.

Collection trajectory i of a dataset with data seed s resets its env with
`trajectory_seed(s, i)`, which lies in [0, 2**31). Evaluation episodes use
`evaluation_seed(run_seed, episode)`, which lies in [2**31, 2**32). The two ranges are
disjoint by construction, so no evaluation episode replays a training trajectory.
Validation episodes (tuning, and the energy-landscape probe that guides it) use
`validation_seed(episode)`, in the top of [2**31, 2**32) above every evaluation seed: disjoint
from both, so nothing is tuned on an evaluation episode. A closed-loop run on the validation split
(`hjepa evaluate --split validation`) plays episode i of run seed s on
`validation_run_seed(s, i)` = `validation_seed(1000 s + i)`: each run seed owns a block of 1,000.
"""

from __future__ import annotations

MAX_TRAJECTORIES = 1_000_000  # per dataset; keeps trajectory seeds of different data seeds apart
MAX_DATA_SEED = 2**31 // MAX_TRAJECTORIES - 1
EVALUATION_SEED_BASE = 2**31
MAX_EPISODES = 100_000  # per evaluation
MAX_RUN_SEED = (2**31) // MAX_EPISODES - 1


def trajectory_seed(data_seed: int, index: int) -> int:
    if not 0 <= data_seed <= MAX_DATA_SEED:
        raise ValueError(f"data seed must be in [0, {MAX_DATA_SEED}], got {data_seed}")
    if not 0 <= index < MAX_TRAJECTORIES:
        raise ValueError(f"trajectory index must be in [0, {MAX_TRAJECTORIES}), got {index}")
    return data_seed * MAX_TRAJECTORIES + index


def evaluation_seed(run_seed: int, episode: int) -> int:
    if not 0 <= run_seed <= MAX_RUN_SEED:
        raise ValueError(f"run seed must be in [0, {MAX_RUN_SEED}], got {run_seed}")
    if not 0 <= episode < MAX_EPISODES:
        raise ValueError(f"episode index must be in [0, {MAX_EPISODES}), got {episode}")
    return EVALUATION_SEED_BASE + run_seed * MAX_EPISODES + episode


VALIDATION_SEED_BASE = EVALUATION_SEED_BASE + (MAX_RUN_SEED + 1) * MAX_EPISODES
MAX_VALIDATION_EPISODES = 2**32 - VALIDATION_SEED_BASE


def validation_seed(episode: int) -> int:
    if not 0 <= episode < MAX_VALIDATION_EPISODES:
        raise ValueError(f"validation episode index must be in [0, {MAX_VALIDATION_EPISODES}), got {episode}")
    return VALIDATION_SEED_BASE + episode


VALIDATION_EPISODES_PER_RUN_SEED = 1000  # a validation run seed's block of episodes
MAX_VALIDATION_RUN_SEED = MAX_VALIDATION_EPISODES // VALIDATION_EPISODES_PER_RUN_SEED - 1


def validation_run_seed(run_seed: int, episode: int) -> int:
    """Episode `episode` of a closed-loop run on the validation split with run seed `run_seed`."""
    if not 0 <= run_seed <= MAX_VALIDATION_RUN_SEED:
        raise ValueError(f"validation run seed must be in [0, {MAX_VALIDATION_RUN_SEED}], got {run_seed}")
    if not 0 <= episode < VALIDATION_EPISODES_PER_RUN_SEED:
        raise ValueError(f"validation episode index must be in [0, {VALIDATION_EPISODES_PER_RUN_SEED}), got {episode}")
    return validation_seed(run_seed * VALIDATION_EPISODES_PER_RUN_SEED + episode)
