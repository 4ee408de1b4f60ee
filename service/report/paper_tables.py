"""The paper's numbers, and which of our runs each of its rows is compared with.

Every value below is copied from the paper ("Scaling Laws and Architectural Advances of Hierarchical
JEPA (H-JEPA) Model for Planning, Control and Robotics in Physical Systems", §IX), table by table:

- Table I   "Comparison of manual and automated workflow" (§IX-A): time (h), iterations, consistency (σ);
- Table II  "Downstream task performance" (§IX-B): success (%) per method and task;
- Table III "Scaling behaviour on Push task" (§IX-C): params (M), levels, success (%), σ;
- Table IV  "Effect of dataset size on Push success" (§IX-D): data share, trajectories, success (%), σ;
- Table V   "Ablation study on Push task" (§IX-E): success (%) and the paper's comment.

A row is compared with the runs its `Match` selects: a planner kind, a task, and the model settings
that make the paper's variant (a preset, the levels built, the stride K, a data fraction, one ablation
flag, a model shared by both tasks). Runs of one spec (one cell, several seeds) are one comparison;
when several cells fit a row, each is shown under it. A row no run fits reads "not run": nothing is
put in its place.

The paper's sizes (Tables III and IV) are those of its ViT presets (`hjepa_core.configs.presets`:
tiny, small, base, hier_k4, hier_k8). At CPU scale a row also accepts the CPU preset of the same rank
(our choice, stated in the report): Tiny ~ nano, Small ~ micro, Base ~ mini with one level; the
hierarchical rows ~ micro with two levels at stride K.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# the compared quantities (column names), shared by the collector and the renderers
TIME_H = "Time (h)"
ITERATIONS = "Iterations"
CONSISTENCY = "Consistency (σ)"
SUCCESS = "Success (%)"
SIGMA = "σ"
PARAMS_M = "Params (M)"
LEVELS = "Levels"
TRAJECTORIES = "Trajectories"
COMMENT = "Comment"  # Table V's remark, the paper's only
COLLAPSE = "Collapse detector"  # ours only: the verdict per run

NO_ABLATION = ""  # Match.ablation: no ablation flag set
ABLATIONS = ("no_level2", "no_goal_token", "no_var_reg", "shared_predictor", "no_horizon_embedding")
ITERATION_THRESHOLD = 0.5  # Table I's "success threshold"; the paper does not give its value


@dataclass(frozen=True)
class Match:
    """Which runs a paper row compares with; a field left None accepts any value."""

    task: str
    planners: tuple[str, ...]
    fraction: float | None = 1.0  # data.fraction
    ablation: str | None = NO_ABLATION  # NO_ABLATION, one of ABLATIONS, or None (any: baselines have no model)
    presets: tuple[str, ...] | None = None  # model.preset
    levels: int | None = None  # levels built (1 under no_level2)
    stride: int | None = None  # model.stride (K)
    shared: bool | None = None  # one model trained on both tasks (data.tasks)
    proposal: bool | None = None  # the planner plans around a fitted action proposal (False: plain CEM)
    level2: str | None = None  # hierarchical: how level 2 gives the sub-goal (planner.level2: predict, plan)


@dataclass(frozen=True)
class PaperRow:
    label: str
    values: dict[str, float | str | None]  # by column; None: the paper gives none
    match: Match


@dataclass(frozen=True)
class PaperTable:
    number: str
    title: str
    section: str
    columns: tuple[str, ...]  # compared: the paper's value beside ours
    rows: tuple[PaperRow, ...]
    notes: tuple[str, ...] = ()
    paper_only: tuple[str, ...] = ()  # the paper's columns with nothing of ours beside them
    ours_only: tuple[str, ...] = ()  # ours, with nothing of the paper's beside them
    sigma_columns: tuple[str, ...] = field(default=())  # columns that are σ of success across seeds


def _workflow(label: str, task: str, planner: str, time_h: float, iterations: int, sigma: float) -> PaperRow:
    hjepa = planner != "mpc"
    return PaperRow(label, {TIME_H: time_h, ITERATIONS: iterations, CONSISTENCY: sigma},
                    Match(task, (planner,), fraction=1.0 if hjepa else None, ablation=NO_ABLATION if hjepa else None,
                          levels=2 if hjepa else None))


TABLE_I = PaperTable(
    "I", "Comparison of manual and automated workflow", "§IX-A",
    (TIME_H, ITERATIONS, CONSISTENCY),
    (
        _workflow("Manual MPC (Reach)", "reach", "mpc", 6, 9, 0.04),
        _workflow("Manual MPC (Push)", "push", "mpc", 22, 21, 0.18),
        _workflow("H-JEPA (Reach)", "reach", "hierarchical", 19, 5, 0.06),
        _workflow("H-JEPA (Push)", "push", "hierarchical", 20, 6, 0.09),
    ),
    notes=(
        "Time: ours is the compute wall time of a run's stages (collect + train + evaluate jobs, from their "
        "start and finish); the paper's hours include the engineering work.",
        f"Iterations: the runs of that planner and task, in the order they were submitted (one tuning "
        f"iteration each), until the first whose success reached {ITERATION_THRESHOLD:.0%} (the paper does "
        "not state its threshold).",
        "Consistency: σ of success across seeds (sample standard deviation, ddof = 1).",
    ),
    sigma_columns=(CONSISTENCY,),
)


@dataclass(frozen=True)
class Method:
    """A Table II row: a planner, how it plans, and the paper's figures (None: a row of ours alone)."""

    label: str
    planner: str
    proposal: bool | None = None  # learned planners: around the action proposal (True) or plain CEM (False)
    level2: str | None = None  # hierarchical: planner.level2
    paper: dict[str, float] = field(default_factory=dict)  # by task
    shared_too: bool = False  # also a row for one model trained on both tasks (the paper's setting, §VII-D)


_TABLE_II_METHODS = (
    Method("Manual MPC", "mpc", paper={"reach": 92, "push": 58}),
    Method("Single-Level JEPA Planner", "flat", proposal=False, paper={"reach": 86, "push": 61}, shared_too=True),
    Method("Two-Level H-JEPA Planner", "hierarchical", proposal=False, level2="predict",
           paper={"reach": 89, "push": 71}, shared_too=True),
    Method("Two-Level, level 2 plans", "hierarchical", proposal=False, level2="plan"),
    Method("Action proposal alone", "proposal"),
    Method("Single-Level JEPA Planner + action proposal", "flat", proposal=True),
    Method("Two-Level H-JEPA Planner + action proposal", "hierarchical", proposal=True, level2="predict"),
    Method("Two-Level, level 2 plans + action proposal", "hierarchical", proposal=True, level2="plan"),
    Method("Random actions", "random"),
)
TABLE_II_TASKS = ("reach", "push", "wall")
SHARED_MODEL_TASKS = ("reach", "push")  # the paper's one model serves both of its tasks


def _success(method: Method, task: str, shared: bool | None) -> PaperRow:
    learned = method.planner in ("flat", "hierarchical")
    suffix = {None: "", False: " (a model per task)", True: " (one model, both tasks)"}[shared]
    return PaperRow(f"{method.label}{suffix}, {task.capitalize()}", {SUCCESS: method.paper.get(task)},
                    Match(task, (method.planner,), fraction=1.0 if learned else None,
                          ablation=NO_ABLATION if learned else None, shared=shared if learned else None,
                          levels=2 if method.planner == "hierarchical" else None, proposal=method.proposal,
                          level2=method.level2))


TABLE_II = PaperTable(
    "II", "Downstream task performance", "§IX-B",
    (SUCCESS,),
    tuple(
        _success(method, task, shared)
        for method in _TABLE_II_METHODS
        for shared in ((False, True) if method.shared_too else (None,))
        for task in (SHARED_MODEL_TASKS if shared else TABLE_II_TASKS)
    ),
    notes=(
        "The paper's planners are plain CEM on the world model's energy: the single-level planner, and Algorithm "
        "1 with the sub-goal of the paper's level-2 predictor (Eq. 7). Our rows of these carry the paper's "
        "figures; every other row is ours alone.",
        "What planning adds: `Action proposal alone` acts the cloned goal-conditioned policy without any planning, "
        "and the `+ action proposal` rows plan around it (CEM starts at its rollout and pays for leaving it). A "
        "`+ action proposal` row's success is the cloned policy's as much as the world model's; compare it with "
        "the proposal alone, and the plain rows with each other.",
        "`level 2 plans`: level-2 CEM over macro-action sequences gives level 1 its sub-goal (planner.level2: plan) "
        "instead of the Eq. 7 regression (predict).",
        "Wall: Reach behind a wall with one door (ours; the paper has no such task): the straight line to the "
        "target always meets the wall, so a greedy planner fails.",
        "The paper reports one figure per planner and task, from one model reused across both tasks (§VII-D); "
        "it stands beside both our per-task models and our one model trained on a Reach + Push collection.",
        "Random actions: our lower bound; the paper has no such row.",
    ),
)


def _size(label: str, presets: tuple[str, ...], levels: int, stride: int | None, params_m: float,
          success: float, sigma: float) -> PaperRow:
    planner = "flat" if levels == 1 else "hierarchical"
    return PaperRow(label, {PARAMS_M: params_m, LEVELS: levels, SUCCESS: success, SIGMA: sigma},
                    Match("push", (planner,), presets=presets, levels=levels, stride=stride))


TABLE_III = PaperTable(
    "III", "Scaling behaviour on Push task", "§IX-C",
    (PARAMS_M, LEVELS, SUCCESS, SIGMA),
    (
        _size("Tiny", ("tiny", "nano"), 1, None, 12, 41, 0.12),
        _size("Small", ("small", "micro"), 1, None, 28, 53, 0.10),
        _size("Base", ("base", "mini"), 1, None, 60, 61, 0.09),
        _size("Hierarchical K = 4", ("hier_k4", "micro"), 2, 4, 32, 65, 0.08),
        _size("Hierarchical K = 8", ("hier_k8", "micro"), 2, 8, 36, 71, 0.07),
    ),
    notes=(
        "Paper scale: the presets tiny, small, base, hier_k4, hier_k8 (within 15 % of the paper's counts). "
        "CPU scale, our analogues of the same rank: nano, micro, mini with one level; micro with two levels "
        "at K = 4 and K = 8.",
        "Params: P as the train stage counted it (the `params` metric).",
    ),
    sigma_columns=(SIGMA,),
)


def _data(share: float, trajectories: str, success: float, sigma: float) -> PaperRow:
    return PaperRow(f"{share:.0%}", {TRAJECTORIES: trajectories, SUCCESS: success, SIGMA: sigma},
                    Match("push", ("hierarchical",), fraction=share, levels=2))


TABLE_IV = PaperTable(
    "IV", "Effect of dataset size on Push success", "§IX-D",
    (TRAJECTORIES, SUCCESS, SIGMA),
    (_data(0.25, "50k", 49, 0.11), _data(0.5, "100k", 60, 0.09), _data(0.75, "150k", 67, 0.08),
     _data(1.0, "200k", 71, 0.07)),
    notes=("The base two-level H-JEPA (hierarchical planner, two levels) at each data fraction; Trajectories: D "
           "as the train stage loaded it (the `trajectories` metric).",),
    sigma_columns=(SIGMA,),
)


def _ablation(label: str, flag: str, success: float, comment: str) -> PaperRow:
    planners = ("flat", "hierarchical") if flag == "no_level2" else ("hierarchical",)
    return PaperRow(label, {SUCCESS: success, COMMENT: comment},
                    Match("push", planners, ablation=flag, levels=1 if flag == "no_level2" else 2))


TABLE_V = PaperTable(
    "V", "Ablation study on Push task", "§IX-E",
    (SUCCESS,),
    (
        _ablation("Full H-JEPA", NO_ABLATION, 71, "Baseline hierarchical model"),
        _ablation("No level-2 predictor", "no_level2", 61, "Loses temporal abstraction"),
        _ablation("No goal token", "no_goal_token", 56, "Poor goal discrimination"),
        _ablation("No variance regularizer", "no_var_reg", 47, "Collapse observed in some runs"),
        _ablation("Shared predictor head only", "shared_predictor", 59, "Interference across timescales"),
        _ablation("No horizon embedding", "no_horizon_embedding", 63, "Temporal ambiguity"),
    ),
    notes=("Rows in the paper's order, each one `ablations` flag of the spec (full data); the collapse "
           "detector's verdict (`hjepa_core.training.collapse`) is given for every run.",
           "Beside each ablated run's RankMe, its share of the full model's mean RankMe: the detector looks for "
           "near-constant embeddings (§XIII-B) and lets a partial collapse pass, which this share shows.",),
    paper_only=(COMMENT,),
    ours_only=(COLLAPSE,),
)

PAPER_TABLES: tuple[PaperTable, ...] = (TABLE_I, TABLE_II, TABLE_III, TABLE_IV, TABLE_V)
