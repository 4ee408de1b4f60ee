# The paper-scale training recipe (Table VII), for a GPU node:
#   hjepa collect --task push --obs-mode pixels --image-size 64 --trajectories 200000 \
#                 --policy-mix scripted=0.7,random=0.3 --out data/push64
#   hjepa train --dataset data/push64 --out runs/push64 --config examples/recipes/paper_train.yaml
# The paper's stacked-frame encoder (k = 4 frames, proprio with the end-effector velocity) and the
# paper's Hierarchical K = 4 preset (about 32 M parameters, Table III) at batch 128, lr 2e-4, mixed
# precision. The CPU recipe (`hjepa collect --task T` and `hjepa train` with no flags) differs in the
# observations (state, not pixels), the data (1,000 expert trajectories), the latent (per frame, no
# velocity: see docs/results.md for why), the preset, the batch and the steps. Sized for GPUs;
# the 18 GPU-hours are the paper's figure.
model:
  preset: hier_k4
  frame_stack: 4
  proprio_velocity: true
train:
  steps: 100000
  batch_size: 128
  lr: 2.0e-4
  checkpoint_every: 5000
  log_every: 100
  device: cuda
  amp: true
