# The embedded demo's main sweep: `hjepa demo` submits it with demo_sweep_flat.yaml (one level) and
# demo_sweep_levels3.yaml (three levels), then fits Eq. 15 over the Reach runs of all three
# (factors P, D, L). Submit it alone with `hjepa submit examples/demo_sweep.yaml`.
#
# Reach with a two-level H-JEPA planned by Algorithm 1 (hierarchical CEM), over three CPU model
# sizes x three data fractions x two seeds = 18 runs. Sized for minutes on a CPU (the measured time and
# figures of one whole demo: docs/demo.md#figures): state observations, 120 trajectories of 40 steps
# (70 % scripted, 30 % random: with less data than the CPU recipe's 1,000 expert trajectories, success
# still varies), 300 training steps, 8 evaluation episodes, the first of them saved as a rollout GIF.
# It was sized so that success rose with the model size and the data, which is what the scaling fit
# needs; a partial run of the current planner defaults did not show it (docs/demo.md#figures).
# docs/results-summary.md holds the full recipe's figures.
# No action proposal (ModelConfig.action_proposal, on by default in state mode): its fit gets only the
# training's 300 steps here, and with it mini's hierarchical runs did worse and L showed no effect
# (docs/results.md#the-demo).
name: demo-reach-levels2
base:
  task: reach
  data: {trajectories: 120, shard_size: 30, episode_steps: 40, obs_mode: state,
         policy_mix: {fractions: {scripted: 0.7, random: 0.3}}}  # the mix the demo's figures were measured on
  model: {preset: micro, levels: 2, action_proposal: false}
  train: {steps: 300, batch_size: 64, log_every: 10, checkpoint_every: 100, device: cpu}
  planner: {kind: hierarchical, device: cpu}
  evaluation: {episodes: 8, media_episodes: 1, diversity_goals: 0, prediction_windows: 32}
  resources:  # one core per stage, so two stages share a two-core machine
    collect: {num_cpus: 1, memory_mb: 1024}
    train: {num_cpus: 1, memory_mb: 2048}
    evaluate: {num_cpus: 1, memory_mb: 1024}
grid:
  model.preset: [nano, micro, mini]
  data.fraction: [0.25, 0.5, 1.0]
seeds: [0, 1]
