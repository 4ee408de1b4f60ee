# Table V (§IX-E), the ablations on Push, in the paper's order: the full H-JEPA (the study's base model),
# then one `ablations` flag each. Without the level-2 predictor the model has one level, so it is planned
# flat (its own sweep); the others are planned hierarchically. `hjepa report` gives the collapse
# detector's verdict per run beside each row. The paper gives no σ for Table V, so at cpu scale its
# rows run 3 seeds, which keeps the CPU study small. The full model's seeds 0-2 share their jobs with
# Table II's cell, which runs 5, and the report counts that cell's 5 seeds.
table: V
sweeps:
  - name: paper-table5
    base: {task: push, planner: {kind: hierarchical}}
    grid:
      ablations:
        - {}
        - {no_goal_token: true}
        - {no_var_reg: true}
        - {shared_predictor: true}
        - {no_horizon_embedding: true}
    scales:
      cpu: {seeds: [0, 1, 2]}
  - name: paper-table5-no-level2
    base: {task: push, ablations: {no_level2: true}, planner: {kind: flat}}
    scales:
      cpu: {seeds: [0, 1, 2]}
