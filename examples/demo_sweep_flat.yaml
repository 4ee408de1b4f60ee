# The embedded demo's one-level half of the Push grid (see demo_sweep.yaml): the same sizes,
# fractions and seeds with a flat (one-level) JEPA, planned by level-1 CEM toward the goal. A
# separate sweep because a one-level model cannot be planned hierarchically: the planner follows
# the levels, and a grid varies its axes independently. 18 runs; tiny CPU runs, as there.
name: demo-push-levels1
base:
  task: push
  data: {trajectories: 120, shard_size: 30, episode_steps: 40, image_size: 32, obs_mode: pixels}
  model: {preset: micro, levels: 1}
  train: {steps: 150, batch_size: 32, log_every: 10, checkpoint_every: 50, device: cpu}
  planner: {kind: flat, device: cpu}
  evaluation: {episodes: 8, media_episodes: 1, diversity_goals: 0, prediction_windows: 32}
  resources:  # one core per stage, so two stages share this machine's two cores
    collect: {num_cpus: 1, memory_mb: 1024}
    train: {num_cpus: 1, memory_mb: 2048}
    evaluate: {num_cpus: 1, memory_mb: 1024}
grid:
  model.preset: [nano, micro, mini]
  data.fraction: [0.25, 0.5, 1.0]
seeds: [0, 1]
