"""Env speed: Reach/Push steps per second (64x64 pixels + proprio) against a bare MuJoCo loop.

The bare loop drives the same Push scene (same model, same start state) through the mocap poses
(end-effector and fingers) the Push env just went through, with the same physics substeps and one render per step and no env
logic around it. Timing runs in short interleaved chunks (push, bare, reach, push, ...) so a
busy shared machine slows all alike; each rate is the median over chunks and `ratio` is the
median of the per-chunk push / bare ratios. Only `step` calls are timed, not resets.
If the trajectory store's collector (`hjepa_core.data.collect`) exists, it also measures
`collect_trajectories_per_s` and `bytes_per_trajectory` of a small Push collection.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from hjepa_core.configs.env import EnvConfig
from hjepa_core.envs import make_env, scene


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--chunks", type=int, default=40, help="interleaved timing chunks per env")
    parser.add_argument("--chunk-steps", type=int, default=50, help="steps per chunk")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--collect-trajectories", type=int, default=20, help="0 skips the collection figures")
    parser.add_argument("--seed", type=int, default=0)


def timed_env_chunk(env, actions: np.ndarray) -> tuple[float, np.ndarray]:
    """Steps per second over `actions` (resets on truncation, untimed), and the poses of the
    scene's mocap bodies (end-effector, fingers, target) after each step."""
    poses = np.empty((len(actions), *env.data.mocap_pos.shape))
    elapsed = 0.0
    for i, action in enumerate(actions):
        start = time.perf_counter()
        _, _, _, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - start
        poses[i] = env.data.mocap_pos
        if truncated:
            env.reset()
    return len(actions) / elapsed, poses


class BareLoop:
    """The Push env's model and start state, driven by MuJoCo alone: per step, put the mocap
    bodies (end-effector, fingers, target) where the env put them, take the same physics
    substeps, render once. (Rendering a scene whose bodies move costs more than re-rendering
    a still one, so the bare loop moves the same bodies.)"""

    def __init__(self, env):
        self.model = env.model
        self.data = mujoco.MjData(self.model)
        mujoco.mj_copyData(self.data, self.model, env.data)
        self.renderer = mujoco.Renderer(self.model, env.cfg.image_size, env.cfg.image_size)
        self.camera = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, scene.CAMERA)
        self.substeps = env.cfg.physics_substeps

    def timed_chunk(self, poses: np.ndarray) -> float:
        model, data, renderer = self.model, self.data, self.renderer
        start = time.perf_counter()
        for pose in poses:
            data.mocap_pos[:] = pose
            mujoco.mj_step(model, data, nstep=self.substeps)
            renderer.update_scene(data, camera=self.camera)
            renderer.render()
        return len(poses) / (time.perf_counter() - start)

    def close(self) -> None:
        self.renderer.close()


def collection_figures(n_trajectories: int, image_size: int, seed: int) -> dict[str, float]:
    """Trajectories per second and stored bytes per trajectory of a Push collection, if the
    collector exists (it belongs to the trajectory store)."""
    try:
        from hjepa_core.data.collect import collect
    except ImportError:
        return {}
    from hjepa_core.configs.data import CollectSpec

    spec = CollectSpec(
        env=EnvConfig(task="push", obs_mode="pixels", image_size=image_size),
        trajectories=n_trajectories,
        shard_size=n_trajectories,
        data_seed=seed,
    )
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        manifest = collect(spec, Path(tmp))
        elapsed = time.perf_counter() - start
    return {
        "collect_trajectories_per_s": n_trajectories / elapsed,
        "bytes_per_trajectory": manifest.total_bytes / n_trajectories,  # compressed shard bytes
    }


def run(args: argparse.Namespace) -> dict:
    rng = np.random.default_rng(args.seed)
    actions = rng.uniform(-1.0, 1.0, size=(args.chunks, args.chunk_steps, 4)).astype(np.float32)
    reach = make_env(EnvConfig(task="reach", obs_mode="pixels", image_size=args.image_size))
    push = make_env(EnvConfig(task="push", obs_mode="pixels", image_size=args.image_size))
    reach.reset(seed=args.seed)
    push.reset(seed=args.seed)
    bare = BareLoop(push)
    rates: dict[str, list[float]] = {"bare": [], "reach": [], "push": []}
    for chunk in actions:
        push_rate, poses = timed_env_chunk(push, chunk)
        rates["push"].append(push_rate)
        rates["bare"].append(bare.timed_chunk(poses))
        rates["reach"].append(timed_env_chunk(reach, chunk)[0])
    for closable in (reach, push, bare):
        closable.close()
    paired = [p / b for p, b in zip(rates["push"], rates["bare"])]
    result = {
        "reach_steps_per_s": round(statistics.median(rates["reach"]), 1),
        "push_steps_per_s": round(statistics.median(rates["push"]), 1),
        "bare_steps_per_s": round(statistics.median(rates["bare"]), 1),
        "ratio": round(statistics.median(paired), 3),
        "image_size": args.image_size,
        "chunks": args.chunks,
        "chunk_steps": args.chunk_steps,
    }
    if args.collect_trajectories > 0:
        collected = collection_figures(args.collect_trajectories, args.image_size, args.seed)
        result.update({k: round(v, 2) for k, v in collected.items()})
    return result
