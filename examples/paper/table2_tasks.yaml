# Table II (§IX-B), downstream success per planner and task: manual MPC, the single-level planner (flat),
# the two-level H-JEPA planner (hierarchical) and random actions (ours, a floor), on Reach and Push.
# Flat and hierarchical plan with one trained model per task and seed (they differ in the evaluation
# only); MPC and random need no data and no model.
# The second sweep is the paper's own setting (§VII-D): one model trained on a Reach + Push collection
# (data.tasks), evaluated on both tasks: one more collection and one training per seed. At paper scale
# only (`only_at`): on the CPU it would add ~0.3 h; its Table II rows then read "not run".
table: II
sweeps:
  - name: paper-table2
    base: {task: reach, planner: {kind: mpc}}
    grid:
      task: [reach, push]
      planner.kind: [mpc, flat, hierarchical, random]
  - name: paper-table2-one-model
    only_at: [paper]
    base: {task: reach, data: {tasks: [reach, push]}, planner: {kind: hierarchical}}
    grid:
      task: [reach, push]
      planner.kind: [flat, hierarchical]
