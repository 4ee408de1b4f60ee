# Table III (§IX-C), scaling with model size on Push: three one-level models planned flat, and the
# two-level model at strides K = 4 and K = 8 planned hierarchically.
# paper: the presets tiny, small, base (one level) and hier_k4, hier_k8. cpu: the CPU presets of the same
# rank (nano, micro, mini with one level; micro with two levels at K = 4 and 8), the report's rule.
# The K = 4 model is the study's base model, trained once for Tables I, II, IV and V as well.
table: III
sweeps:
  - name: paper-table3-flat
    base: {task: push, model: {levels: 1}, planner: {kind: flat}}
    scales:
      cpu: {grid: {model.preset: [nano, micro, mini]}}
      paper: {grid: {model.preset: [tiny, small, base]}}
  - name: paper-table3-hierarchical
    base: {task: push, planner: {kind: hierarchical}}
    scales:
      cpu: {grid: {model.stride: [4, 8]}}
      paper: {grid: {model.preset: [hier_k4, hier_k8]}}
