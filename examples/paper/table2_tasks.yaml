# Table II (§IX-B), downstream success per planner and task: manual MPC, the single-level planner (flat),
# the two-level H-JEPA planner (hierarchical) and random actions (ours, a floor), on Reach and Push, and on
# Wall (ours: Reach behind a wall with one door, which a greedy planner cannot solve).
# Beside the paper's planners, what planning adds: the action proposal alone (the cloned policy, no planning),
# and each planner both as the paper's plain CEM on the world model's energy (planner.use_proposal: false) and
# planning around the action proposal; the hierarchical planner both with the paper's Eq. 7 sub-goal
# (planner.level2: predict) and with level-2 CEM over macro-actions (plan). All learned rows of a task and
# seed plan with one trained model (they differ in the evaluation only); MPC and random need no model.
# On Wall the hierarchical planner scores the sub-goal alone (planner.objective.final_goal_weight: 0): the
# default final-goal term corrects a weak level 2 on Reach and Push, and leads into the wall on Wall.
# The last sweep is the paper's own setting (§VII-D): one model trained on a Reach + Push collection
# (data.tasks), evaluated on both tasks: one more collection and one training per seed. At paper scale
# only (`only_at`): on the CPU it would add a collection and a training per seed to the study; its Table II
# rows then read "not run".
table: II
sweeps:
  - name: paper-table2
    base: {task: reach, planner: {kind: mpc}}
    grid:
      task: [reach, push, wall]
      planner.kind: [mpc, proposal, random]
  - name: paper-table2-flat
    base: {task: reach, planner: {kind: flat}}
    grid:
      task: [reach, push, wall]
      planner.use_proposal: [false, true]
  - name: paper-table2-hierarchical
    base: {task: reach, planner: {kind: hierarchical}}
    grid:
      task: [reach, push]
      planner.level2: [predict, plan]
      planner.use_proposal: [false, true]
  - name: paper-table2-hierarchical-wall  # the sub-goal alone: the final-goal term is greedy (into the wall)
    base: {task: wall, planner: {kind: hierarchical, objective: {final_goal_weight: 0.0}}}
    grid:
      planner.level2: [predict, plan]
      planner.use_proposal: [false, true]
  - name: paper-table2-one-model
    only_at: [paper]
    base: {task: reach, data: {tasks: [reach, push]}, planner: {kind: hierarchical, use_proposal: false}}
    grid:
      task: [reach, push]
      planner.kind: [flat, hierarchical]
