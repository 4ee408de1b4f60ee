# Table IV (§IX-D), data on Push: the base two-level H-JEPA trained on 25, 50, 75 and 100 % of one
# collection (nested prefixes of it: one collection for every fraction). paper: 50k to 200k trajectories;
# cpu: 75 to 300. The 100 % model is the study's base model (Tables I, II, III and V).
table: IV
sweeps:
  - name: paper-table4
    base: {task: push, planner: {kind: hierarchical}}
    grid:
      data.fraction: [0.25, 0.5, 0.75, 1.0]
