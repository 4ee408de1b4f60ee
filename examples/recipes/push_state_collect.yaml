# The state-mode Push recipe that plans (docs/results.md §12): 1,000 trajectories of the scripted push
# expert only, state observations (no pixels), then the default training for 4,000 steps:
#   hjepa collect --config examples/recipes/push_state_collect.yaml --out data/push-state
#   hjepa train --dataset data/push-state --out runs/push-state --steps 4000
#   hjepa evaluate --checkpoint runs/push-state/final.pt --planner hierarchical --seeds 0 1 2 3 4
# In state mode the model fits an action proposal after training (ModelConfig.action_proposal), the
# goal-conditioned policy that takes the pusher around the block; both learned planners plan around it.
# Evaluation seeds 0-4 x 20 episodes: see the README's results table.
env:
  task: push
  obs_mode: state
trajectories: 1000
policy_mix:
  fractions: {scripted: 1.0}
data_seed: 1
