# The embedded demo's main sweep: `hjepa demo` submits it with demo_sweep_flat.yaml (the same
# grid with one level) and demo_reach.yaml (Reach at the default cell), then fits Eq. 15 over
# the Push runs of both (factors P, D, L). Submit it alone with `hjepa submit examples/demo_sweep.yaml`.
#
# Push with a two-level H-JEPA planned by Algorithm 1 (hierarchical CEM), over three CPU model
# sizes x three data fractions x two seeds = 18 runs. Sized for a 2-core CPU: these are tiny runs
# (120 trajectories of 40 steps at 32x32 pixels, 150 training steps, 8 evaluation episodes), far
# below the paper's scale; their success rates show the pipeline working, not the method's merit.
name: demo-push-levels2
base:
  task: push
  data: {trajectories: 120, shard_size: 30, episode_steps: 40, image_size: 32, obs_mode: pixels}
  model: {preset: micro, levels: 2}
  train: {steps: 150, batch_size: 32, log_every: 10, checkpoint_every: 50, device: cpu}
  planner: {kind: hierarchical, device: cpu}
  evaluation: {episodes: 8, media_episodes: 1, diversity_goals: 0, prediction_windows: 32}
  resources:  # one core per stage, so two stages share this machine's two cores
    collect: {num_cpus: 1, memory_mb: 1024}
    train: {num_cpus: 1, memory_mb: 2048}
    evaluate: {num_cpus: 1, memory_mb: 1024}
grid:
  model.preset: [nano, micro, mini]
  data.fraction: [0.25, 0.5, 1.0]
seeds: [0, 1]
