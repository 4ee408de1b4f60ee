# The two scales of the paper's study (`hjepa study paper --scale cpu|paper`, service/studies.py).
#
# Every sweep of examples/paper/table*.yaml is written once, with only what its table varies; the study
# merges it over one of these blocks (mappings merge key by key, a list or a value is replaced whole),
# then over the sweep's own `scales.SCALE` overlay where it has one, names it NAME-SCALE and tags it with
# the study `paper-cpu` or `paper`. Because every table takes its data, model and train blocks from here,
# the runs the tables have in common are the same stage work: one collection per task, and one training
# per (model, seed) whatever the planner and whichever tables use it (stage keys, hjepa_core/configs/stages.py).
#
# cpu: a small CPU machine (two cores): 218 runs in 10 sweeps, 263 distinct jobs (3 collections, 65 trainings, 195
#   evaluations; `hjepa study paper --scale cpu --dry-run` lists them). STATE mode, which the tables allow
#   (they compare planners, sizes, data and ablations, not the encoder). The data, the model and the
#   training are the CPU recipe's, the commands' defaults (1,000 trajectories of the scripted expert, from
#   which the action proposal learns the approach around the block; `micro` with the per-frame latent and
#   latent macro-actions, 3,000 steps at batch 64), written out here so that the study does not move when a
#   default does. 10 episodes per seed; 5 seeds in Tables I-IV (the paper reports σ in I, III and IV), 3 for
#   Table V's ablations (table5_ablations.yaml). Its measured time: docs/report.md#cpu-study-run.
# paper: Table VII and the paper presets, for a Ray cluster with GPUs: 64x64 pixels, 200,000 trajectories
#   (Table IV: 100 % = 200k), the stacked-frame encoder (k = 4 frames, proprio with velocity), hier_k4,
#   100,000 steps at batch 128 with AdamW lr 2e-4 (EMA 0.996 and CEM 64/4/3 over 8 steps are the
#   defaults), CUDA with mixed precision (examples/recipes/paper_train.yaml). 200k trajectories of 100
#   64x64 frames are ~250 GB in memory, hence the train stage's memory.
cpu:
  seeds: [0, 1, 2, 3, 4]
  base:
    data: {trajectories: 1000, shard_size: 25, episode_steps: 100, obs_mode: state,
           policy_mix: {fractions: {scripted: 1.0}}}
    model: {preset: micro}
    train: {steps: 3000, batch_size: 64, log_every: 50, checkpoint_every: 1000, device: cpu}
    planner: {device: cpu}
    evaluation: {episodes: 10, media_episodes: 1}
    resources:  # one core per stage, so two stages share a two-core machine
      collect: {num_cpus: 1, memory_mb: 1024}
      train: {num_cpus: 1, memory_mb: 2048}
      evaluate: {num_cpus: 1, memory_mb: 1024}
paper:
  seeds: [0, 1, 2, 3, 4]
  base:
    data: {trajectories: 200000, shard_size: 250, episode_steps: 100, obs_mode: pixels, image_size: 64,
           policy_mix: {fractions: {random: 0.3, scripted: 0.7}}}  # §VII-B: a mixture of random and scripted
    model: {preset: hier_k4, frame_stack: 4, proprio_velocity: true,
            action_proposal: true}  # Table II's proposal rows; the planners' plain rows turn it off
    train: {steps: 100000, batch_size: 128, lr: 2.0e-4, log_every: 100, checkpoint_every: 5000, device: cuda, amp: true}
    planner: {device: cuda}
    evaluation: {episodes: 20, media_episodes: 2}
    resources:
      collect: {num_cpus: 1, memory_mb: 4096}
      train: {num_cpus: 8, num_gpus: 1, memory_mb: 300000}
      evaluate: {num_cpus: 2, num_gpus: 0.25, memory_mb: 8192}
