# The embedded demo's Reach run: the default cell of demo_sweep.yaml (micro preset, all the data,
# two levels, hierarchical planning) on the Reach task, two seeds. Tiny CPU runs, as there.
name: demo-reach
base:
  task: reach
  data: {trajectories: 120, shard_size: 30, episode_steps: 40, image_size: 32, obs_mode: pixels}
  model: {preset: micro, levels: 2}
  train: {steps: 150, batch_size: 32, log_every: 10, checkpoint_every: 50, device: cpu}
  planner: {kind: hierarchical, device: cpu}
  evaluation: {episodes: 8, media_episodes: 1, diversity_goals: 0, prediction_windows: 32}
  resources:
    collect: {num_cpus: 1, memory_mb: 1024}
    train: {num_cpus: 1, memory_mb: 2048}
    evaluate: {num_cpus: 1, memory_mb: 1024}
seeds: [0, 1]
