"""Closed-loop evaluation: learned planners cannot read simulator state, the frame buffer, metrics on a
hand-made episode log, held-out latent prediction error, media, and the evaluate stage end to end."""

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest
import torch

from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.evaluation import EvalConfig, EvalSpec, ProbeConfig
from hjepa_core.configs.planner import PlannerConfig
from hjepa_core.configs.seeds import (
    EVALUATION_SEED_BASE,
    MAX_VALIDATION_RUN_SEED,
    evaluation_seed,
    trajectory_seed,
    validation_run_seed,
    validation_seed,
)
from hjepa_core.envs import make_env
from hjepa_core.evaluation.episode import EpisodeLog, FrameBuffer, run_episode
from hjepa_core.evaluation.evaluate import check_model_fits, evaluate, evaluate_model, torch_threads
from hjepa_core.evaluation.media import (
    LABEL_PX,
    MIN_PANEL_PX,
    nearest_frames,
    rollout_frames,
    side_by_side,
    write_rollout_gif,
)
from hjepa_core.evaluation.metrics import (
    aggregate_seeds,
    consistency_sigma,
    episode_success,
    episode_windows,
    iterations_to_threshold,
    latent_prediction_error,
    plan_diversity,
    summarize_episodes,
)
from hjepa_core.logging import MemoryLogger
from hjepa_core.planning import make_planner
from tests.core.planning_double import KinematicDouble


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Planning's small batched ops run fastest on one thread; on a shared CPU more can be many times slower."""
    with torch_threads(1):
        yield


REACH = EnvConfig(task="reach", obs_mode="state", episode_steps=30)
SEED = trajectory_seed(7, 0)


class SimStateTripwire(gym.Wrapper):
    """The real env, with its simulator-state doors wired to fail loudly."""

    def goal_observation(self):
        return self.env.goal_observation()

    def sim_state(self):
        raise AssertionError("simulator state was read during an episode")

    def set_sim_state(self, state):
        raise AssertionError("simulator state was written during an episode")


@pytest.mark.parametrize("kind", ["flat", "hierarchical", "random"])
def test_learned_planners_run_without_any_access_to_simulator_state(kind):
    model = KinematicDouble(REACH)
    planner = make_planner(PlannerConfig(kind=kind), model)
    log = run_episode(SimStateTripwire(make_env(REACH)), planner, SEED)
    assert log.steps == REACH.episode_steps and not log.reads_state
    if kind != "random":
        assert log.successes[-1]


def test_the_tripwire_catches_a_planner_that_reads_state():
    planner = make_planner(PlannerConfig(kind="mpc"), env=REACH)
    with pytest.raises(AssertionError, match="simulator state was read"):
        run_episode(SimStateTripwire(make_env(REACH)), planner, SEED)


def test_planners_see_read_only_observation_stacks_only():
    env = make_env(REACH)
    seen = []

    class Spy:
        name, reads_state, frame_stack = "spy", False, 3

        def reset(self, goal, seed):
            seen.append(goal)

        def act(self, history):
            seen.append(history)
            return np.zeros(4, dtype=np.float32)

    run_episode(env, Spy(), SEED)
    for stack in seen:
        assert set(stack.arrays) == {"state", "proprio"}
        assert stack.frames == 3
        assert not any(a.flags.writeable for a in stack.arrays.values())
        assert not hasattr(stack, "env")


def test_frame_buffer_pads_at_reset_by_repeating_the_first_observation():
    buffer = FrameBuffer(4)
    first = {"proprio": np.full(7, 1.0, np.float32)}
    buffer.reset(first)
    assert np.all(buffer.stack().arrays["proprio"] == 1.0)
    buffer.push({"proprio": np.full(7, 2.0, np.float32)})
    buffer.push({"proprio": np.full(7, 3.0, np.float32)})
    np.testing.assert_array_equal(buffer.stack().arrays["proprio"][:, 0], [1.0, 1.0, 2.0, 3.0])
    for v in range(4, 7):
        buffer.push({"proprio": np.full(7, float(v), np.float32)})
    np.testing.assert_array_equal(buffer.stack().arrays["proprio"][:, 0], [3.0, 4.0, 5.0, 6.0])


def _log(seed, distances, threshold=0.05, plan_ms=None):
    return EpisodeLog(
        seed=seed,
        distances=list(distances),
        successes=[d < threshold for d in distances],
        plan_ms=list(plan_ms or [1.0] * len(distances)),
    )


def test_metrics_on_a_hand_made_episode_log():
    logs = [
        _log(1, [0.3, 0.04, 0.02], plan_ms=[2.0, 4.0, 6.0]),  # success at end and ever
        _log(2, [0.3, 0.04, 0.2]),  # ever, not at the end
        _log(3, [0.3, 0.2, 0.1]),  # never
        _log(4, [0.06, 0.07, 0.01]),  # success at end
    ]
    assert episode_success(logs[1]) == (False, True)
    summary = summarize_episodes(logs)
    assert summary["episodes"] == 4
    assert summary["success_rate"] == pytest.approx(0.5)
    assert summary["ever_success_rate"] == pytest.approx(0.75)
    assert summary["final_distance_mean"] == pytest.approx((0.02 + 0.2 + 0.1 + 0.01) / 4)
    assert summary["final_distance_std"] == pytest.approx(np.std([0.02, 0.2, 0.1, 0.01], ddof=1))
    assert summary["plan_ms_per_action"] == pytest.approx((2 + 4 + 6 + 9 * 1.0) / 12)
    assert summary["reads_state"] == 0.0
    # a stricter threshold, recomputed from distances
    strict = summarize_episodes(logs, threshold_m=0.015)
    assert strict["success_rate"] == pytest.approx(0.25) and strict["ever_success_rate"] == pytest.approx(0.25)


def test_metrics_across_seeds_and_table_i_workflow_metrics():
    per_seed = {0: {"success_rate": 0.9, "plan_ms_per_action": 2.0}, 1: {"success_rate": 0.7, "plan_ms_per_action": 4.0},
                2: {"success_rate": 0.8, "plan_ms_per_action": 3.0}}
    agg = aggregate_seeds(per_seed)
    assert agg["seeds"] == [0, 1, 2]
    assert agg["per_seed_success"] == [0.9, 0.7, 0.8]
    assert agg["success_rate_mean"] == pytest.approx(0.8)
    assert agg["success_rate_std"] == pytest.approx(0.1)  # sample std of 0.9, 0.7, 0.8
    assert consistency_sigma([0.9, 0.7, 0.8]) == pytest.approx(0.1)
    assert consistency_sigma([0.5]) == 0.0
    assert iterations_to_threshold([0.2, 0.5, 0.85, 0.7, 0.95], threshold=0.8) == 3
    assert iterations_to_threshold([0.2, 0.5], threshold=0.8) is None
    assert plan_diversity([np.array([0.0, 0.0]), np.array([3.0, 4.0]), np.array([0.0, 0.0])]) == pytest.approx(10 / 3)


def _recorded_logs(model, episodes=2):
    env = make_env(REACH)
    planner = make_planner(PlannerConfig(kind="flat"), model)
    return [run_episode(env, planner, trajectory_seed(7, i), record=True) for i in range(episodes)]


def test_episode_windows_follow_the_training_window_contract():
    model = KinematicDouble(REACH, frame_stack=2)
    logs = _recorded_logs(model)
    batch = episode_windows(logs, frame_stack=2, horizon=4, count=10, seed=0)
    assert batch["state"].shape == (10, 6, 17) and batch["proprio"].shape == (10, 6, 7)
    assert batch["actions"].shape == (10, 6, 4) and batch["goal_proprio"].shape == (10, 2, 7)
    # segment index i holds the action taken after observing index i: o_{i+1} = clip(o_i + max_step * a_i)
    low, high = torch.tensor(REACH.workspace_low), torch.tensor(REACH.workspace_high)
    for i in range(5):
        reached = batch["proprio"][:, i, :3] + REACH.max_step_m * batch["actions"][:, i, :3]
        expected = torch.minimum(torch.maximum(reached, low), high)
        assert torch.allclose(batch["proprio"][:, i + 1, :3], expected, atol=1e-5)


def test_latent_prediction_error_is_zero_for_a_faithful_model_and_grows_with_horizon_otherwise():
    faithful = KinematicDouble(REACH, frame_stack=2)
    logs = _recorded_logs(faithful)
    batch = episode_windows(logs, frame_stack=2, horizon=8, count=16, seed=0)
    errors = latent_prediction_error(faithful, batch, horizons=(1, 4, 8))
    assert set(errors) == {"latent_error_h1", "latent_error_h4", "latent_error_h8"}
    assert max(errors.values()) < 1e-4
    biased = KinematicDouble(REACH, frame_stack=2, step_error=0.2)  # predicts 20 % too long steps
    errors = latent_prediction_error(biased, batch, horizons=(1, 4, 8))
    assert 0 < errors["latent_error_h1"] < errors["latent_error_h4"] < errors["latent_error_h8"]


def test_nearest_frames_and_side_by_side_media(tmp_path):
    bank = np.array([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]])
    assert nearest_frames(np.array([[0.9, 1.2], [4.0, 6.0]]), bank).tolist() == [1, 2]
    frames = [np.full((8, 8, 3), i * 20, np.uint8) for i in range(5)]
    goal = np.full((8, 8, 3), 200, np.uint8)
    joined = side_by_side([frames[0], goal, goal], scale=2)
    assert joined.shape == (16, 2 * (3 * 8 + 2 * 2), 3)
    path = write_rollout_gif(tmp_path / "ep.gif", frames, goal, subgoal_frames=frames, fps=10, scale=2)
    gif = iio.imread(path)
    scale = MIN_PANEL_PX // 8  # an 8-pixel frame is enlarged to MIN_PANEL_PX, whatever the smaller scale asked
    assert gif.shape[:3] == (5, LABEL_PX + 8 * scale, scale * (3 * 8 + 2 * 2))
    assert not (tmp_path / "ep.tmp.gif").exists()
    # Each panel has its label above it: dark text on the light strip, the step counting in the frame's.
    strips = gif[:, :LABEL_PX]
    panel = 8 * scale
    for start in (0, panel + 2 * scale, 2 * (panel + 2 * scale)):
        assert (strips[0, :, start:start + panel, :3] < 100).any()  # ink in every panel's strip
    assert (strips[0, :, :panel] != strips[4, :, :panel]).any()  # "frame 0/4" is not "frame 4/4"
    assert (strips[0, :, panel:] == strips[4, :, panel:]).all()  # "goal" and "sub-goal" do not change
    assert (gif[2, LABEL_PX:, :panel, :3] == 40).all()  # the frame itself, upscaled, below its label
    big = rollout_frames(frames, goal, scale=40)  # a larger scale than the minimum is kept
    assert big[0].shape == (LABEL_PX + 8 * 40, 40 * (2 * 8 + 2), 3)


def test_evaluate_a_baseline_end_to_end_deterministically():
    spec = EvalSpec(env=REACH, planner=PlannerConfig(kind="mpc"), evaluation=EvalConfig(episodes=3, media_episodes=0), seed=2)
    logger = MemoryLogger()
    first = evaluate(spec, checkpoint=None, logger=logger)
    assert first["success_rate"] == 1.0 and first["reads_state"] == 1.0 and first["upper_bound"] == 0.0
    assert first["planner"] == "mpc" and first["episode_seeds"] == [evaluation_seed(2, i) for i in range(3)]
    assert all(s >= EVALUATION_SEED_BASE for s in first["episode_seeds"])
    assert [v for _, v in logger.series("episode_success")] == [1.0, 1.0, 1.0]
    again = evaluate(spec)
    timing = {"plan_ms_per_action"}
    assert {k: v for k, v in first.items() if k not in timing} == {k: v for k, v in again.items() if k not in timing}


def test_the_validation_split_plays_its_own_episodes_and_leaves_the_evaluation_spec_unchanged():
    spec = EvalSpec(env=REACH, planner=PlannerConfig(kind="mpc"), evaluation=EvalConfig(episodes=2, media_episodes=0),
                    seed=1, split="validation")
    result = evaluate(spec)
    assert result["split"] == "validation"
    assert result["episode_seeds"] == [validation_run_seed(1, i) for i in range(2)] == [validation_seed(1000), validation_seed(1001)]
    reported = evaluate(spec.model_copy(update={"split": "evaluation"}))
    assert not set(result["episode_seeds"]) & set(reported["episode_seeds"])  # disjoint from the evaluation seeds
    assert reported["split"] == "evaluation"
    # The default split dumps as before the field existed: stored evaluate jobs keep their keys.
    assert "split" not in EvalSpec(env=REACH).model_dump()
    assert EvalSpec.model_validate(spec.model_dump()) == spec


@pytest.mark.parametrize(("update", "field"), [({"seed": MAX_VALIDATION_RUN_SEED + 1}, "seed"),
                                               ({"evaluation": {"episodes": 1001}}, "evaluation.episodes")])
def test_a_validation_run_outside_its_range_names_the_field(update, field):
    with pytest.raises(ValueError, match=field):
        EvalSpec.model_validate({"env": REACH.model_dump(), "split": "validation", **update})
    EvalSpec.model_validate({"env": REACH.model_dump(), **update})  # the evaluation split has room for both


def test_evaluate_a_learned_planner_with_media_and_held_out_prediction_error(tmp_path):
    env = REACH.model_copy(update={"obs_mode": "pixels", "image_size": 32, "episode_steps": 20})
    model = KinematicDouble(env, levels=2, frame_stack=2)
    spec = EvalSpec(
        env=env,
        planner=PlannerConfig(kind="hierarchical"),
        evaluation=EvalConfig(episodes=3, media_episodes=1, diversity_goals=3, prediction_windows=8,
                              prediction_horizons=(1, 4)),
    )
    logger = MemoryLogger()
    result = evaluate_model(spec, model, logger, media_dir=tmp_path)
    assert result["reads_state"] == 0.0 and result["planner"] == "hierarchical"
    assert result["plan_diversity"] > 0.0
    assert result["latent_error_h1"] < 1e-4 and result["latent_error_h4"] < 1e-4
    gifs = sorted(tmp_path.glob("*.gif"))
    assert len(gifs) == 1 and logger.artifacts[0][0] == gifs[0]
    frames = iio.imread(gifs[0])
    assert frames.shape[0] == 21  # o_0 ... o_T
    scale = MIN_PANEL_PX // 32  # 32-pixel frames, enlarged to 192 pixels
    assert frames.shape[1:3] == (LABEL_PX + 32 * scale, scale * (3 * 32 + 2 * 2))  # frame | goal | sub-goal view


def test_state_mode_media_render_the_camera_without_changing_the_episodes(tmp_path):
    """In state mode the GIF's frames are the camera's renders of the states the planner saw as vectors."""
    env = REACH.model_copy(update={"image_size": 32, "episode_steps": 12})
    model = KinematicDouble(env, levels=2)
    spec = EvalSpec(env=env, planner=PlannerConfig(kind="hierarchical"),
                    evaluation=EvalConfig(episodes=2, media_episodes=1, diversity_goals=0, prediction_windows=0))
    logger = MemoryLogger()
    with_media = evaluate_model(spec, model, logger, media_dir=tmp_path)
    without = evaluate_model(spec, model)
    timing = {"plan_ms_per_action"}
    assert {k: v for k, v in with_media.items() if k not in timing} == {k: v for k, v in without.items() if k not in timing}
    gifs = sorted(tmp_path.glob("*.gif"))
    assert len(gifs) == 1 and logger.artifacts[0][0] == gifs[0]
    frames = iio.imread(gifs[0])
    scale = MIN_PANEL_PX // 32
    assert frames.shape[:3] == (13, LABEL_PX + 32 * scale, scale * (3 * 32 + 2 * 2))  # frame | goal | sub-goal view
    assert frames[0].std() > 0 and not np.array_equal(frames[0], frames[-1])  # a rendered scene that moves


def test_checkpoints_that_do_not_fit_the_env_name_the_field():
    spec = EvalSpec(env=REACH)
    other_task = KinematicDouble(REACH)
    other_task.action_dim = 6
    with pytest.raises(ValueError, match="action_dim"):
        check_model_fits(other_task, spec)
    pixels = KinematicDouble(REACH.model_copy(update={"obs_mode": "pixels"}))
    with pytest.raises(ValueError, match="obs_mode"):
        check_model_fits(pixels, spec)
    small = KinematicDouble(REACH.model_copy(update={"obs_mode": "pixels", "image_size": 32}))
    with pytest.raises(ValueError, match="image_size"):
        check_model_fits(small, EvalSpec(env=REACH.model_copy(update={"obs_mode": "pixels"})))


@pytest.mark.parametrize(
    "fields, name",
    [({"episodes": 0}, "episodes"), ({"episodes": 2, "media_episodes": 3}, "media_episodes"),
     ({"prediction_horizons": (0, 2)}, "prediction_horizons")],
)
def test_bad_eval_configs_name_the_field(fields, name):
    with pytest.raises(ValueError, match=name):
        EvalConfig(**fields)


# ---------------------------------------------------------------- a real (briefly trained) checkpoint

PIXELS = EnvConfig(task="reach", obs_mode="pixels", image_size=32, episode_steps=12)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A nano H-JEPA trained for two steps on a tiny collected Reach dataset: the real training stage's
    checkpoint format and metadata, not a planning-quality model."""
    from hjepa_core.configs.data import DataConfig
    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.configs.train import TrainConfig, TrainSpec
    from hjepa_core.data import collect
    from hjepa_core.training import train

    root = tmp_path_factory.mktemp("ckpt")
    collect(DataConfig(trajectories=4, episode_steps=24, image_size=32, obs_mode="pixels").collect_spec("reach"), root / "data")
    spec = TrainSpec(model=ModelConfig(preset="nano", image_size=32, obs_mode="pixels"),
                     train=TrainConfig(steps=2, batch_size=8, checkpoint_every=2, device="cpu"))
    return train(spec, root / "data", root / "run")


@pytest.mark.parametrize("kind", ["flat", "hierarchical"])
def test_evaluate_stage_on_a_trained_checkpoint(checkpoint, kind, tmp_path):
    spec = EvalSpec(env=PIXELS, planner=PlannerConfig(kind=kind, device="cpu"),
                    evaluation=EvalConfig(episodes=2, media_episodes=1, diversity_goals=2, prediction_windows=4,
                                          prediction_horizons=(1, 4)))
    result = evaluate(spec, checkpoint, media_dir=tmp_path)
    assert result["planner"] == kind and result["reads_state"] == 0.0 and result["checkpoint_task"] == "reach"
    assert result["checkpoint_step"] == 2 and 0.0 <= result["success_rate"] <= 1.0
    assert np.isfinite(result["latent_error_h1"]) and np.isfinite(result["latent_error_h4"])
    assert "plan_diversity" in result
    assert len(list(tmp_path.glob("*.gif"))) == 1
    assert evaluate(spec, checkpoint)["final_distance_mean"] == result["final_distance_mean"]  # deterministic on CPU


def test_cli_evaluates_a_checkpoint_in_one_command(checkpoint, capsys):
    import json

    from service.cli import main

    code = main(["evaluate", "--checkpoint", str(checkpoint), "--episodes", "2", "--episode-steps", "12",
                 "--seeds", "0", "1", "--media-episodes", "0"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    summary = json.loads(out[-1])
    assert summary["planner"] == "hierarchical" and summary["task"] == "reach"  # defaults from the checkpoint
    assert summary["seeds"] == [0, 1] and len(summary["per_seed_success"]) == 2
    assert {"success_rate_mean", "success_rate_std", "plan_ms_per_action_mean"} <= set(summary)


def test_cli_rejects_bad_input_naming_the_field(checkpoint, capsys):
    from service.cli import main

    assert main(["evaluate", "--planner", "flat", "--task", "reach"]) == 2
    assert "--checkpoint" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--obs-mode", "state", "--episodes", "1", "--media-episodes", "0"]) == 2
    assert "obs_mode" in capsys.readouterr().err
    assert main(["evaluate", "--planner", "mpc", "--task", "reach", "--episodes", "0"]) == 2
    assert "episodes" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--planner", "proposal", "--episodes", "1",
                 "--media-episodes", "0"]) == 2  # a pixel checkpoint fits no action proposal by default
    assert "planner.kind='proposal'" in capsys.readouterr().err
    assert main(["evaluate", "--planner", "mpc", "--task", "reach", "--split", "validation", "--seeds", "0",
                 str(MAX_VALIDATION_RUN_SEED + 1), "--episodes", "1", "--media-episodes", "0"]) == 2
    captured = capsys.readouterr()
    assert "seed: a validation run seed" in captured.err and "seed 0:" not in captured.out  # refused before any episode


def test_real_models_that_cannot_plan_here_fail_naming_the_field():
    from hjepa_core.configs.model import AblationConfig, ModelConfig
    from hjepa_core.models import HJEPA

    flat_only = HJEPA(ModelConfig(preset="nano", obs_mode="pixels", image_size=32), AblationConfig(no_level2=True))
    with pytest.raises(ValueError, match="planner.kind='hierarchical'"):
        evaluate_model(EvalSpec(env=PIXELS, planner=PlannerConfig(kind="hierarchical")), flat_only)
    other_actions = HJEPA(ModelConfig(preset="nano", obs_mode="pixels", image_size=32, action_dim=6))
    with pytest.raises(ValueError, match="action_dim"):
        evaluate_model(EvalSpec(env=PIXELS, planner=PlannerConfig(kind="flat")), other_actions)
    wrong_size = HJEPA(ModelConfig(preset="nano", obs_mode="pixels", image_size=64))
    with pytest.raises(ValueError, match="image_size"):
        evaluate_model(EvalSpec(env=PIXELS, planner=PlannerConfig(kind="flat")), wrong_size)


def test_one_checkpoint_of_a_mixed_collection_evaluates_on_either_task(tmp_path, capsys):
    """Paper §VII-D: one world model for Reach and Push, only the goal changes."""
    from hjepa_core.configs.data import DataConfig
    from hjepa_core.configs.model import ModelConfig
    from hjepa_core.configs.train import TrainConfig, TrainSpec
    from hjepa_core.data import collect
    from hjepa_core.training import train
    from service.cli import main

    data = DataConfig(trajectories=4, episode_steps=12, obs_mode="state", tasks=("reach", "push"))
    collect(data.collect_spec("reach"), tmp_path / "data")
    spec = TrainSpec(model=ModelConfig(preset="nano", obs_mode="state"),
                     train=TrainConfig(steps=2, batch_size=8, checkpoint_every=2, device="cpu"))
    checkpoint = train(spec, tmp_path / "data", tmp_path / "run")
    for task in ("reach", "push"):
        env = EnvConfig(task=task, obs_mode="state", episode_steps=6)
        result = evaluate(EvalSpec(env=env, planner=PlannerConfig(kind="flat", device="cpu"),
                                   evaluation=EvalConfig(episodes=1, media_episodes=0, diversity_goals=0,
                                                         prediction_windows=0, probe=ProbeConfig(states=0))),
                          checkpoint)
        assert result["task"] == task and result["checkpoint_task"] == "reach+push"
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--episodes", "1"]) == 2
    assert "trained on reach and push" in capsys.readouterr().err
