"""What a report shows of the evaluations: a rollout GIF per planner and task (the first GIF of the best
succeeded run's evaluation artifact: each frame beside the goal image, and a hierarchical planner's
sub-goal view), and the energy diagnostics per model and planner (the evaluation's probe_* figures,
else the training probe's latest, `probe_*_{planner}`)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

from service.jobs.states import Stage
from service.report.contents import Image, ProbeRow, Rollout
from service.report.runs import RunFacts, cell_label, provenance

MEDIA_DIR = "media"  # where the evaluate stage writes its GIFs inside the artifact
MAX_GIF_BYTES = 8 << 20  # a larger GIF is named, not embedded
PLANNER_ORDER = ("mpc", "flat", "hierarchical", "proposal", "random", "oracle")
TASK_ORDER = ("reach", "push")
PROBE_PREFIX = "probe_"
PROBE_SKIPPED = {"probe_states"}  # a setting, not a figure


def _order(values: Iterable[str], order: Sequence[str]) -> list[str]:
    return sorted(set(values), key=lambda v: (order.index(v) if v in order else len(order), v))


def rollouts(runs: Sequence[RunFacts], artifact_dir: Path | None) -> list[Rollout]:
    """Per planner and task, the first GIF of the best succeeded run that has one."""
    from service.api.routes.artifacts import local_path

    out = []
    for planner in _order((r.planner for r in runs), PLANNER_ORDER):
        for task in _order((r.task for r in runs if r.planner == planner), TASK_ORDER):
            candidates = sorted((r for r in runs if r.planner == planner and r.task == task and r.succeeded),
                                key=lambda r: (-(r.success or 0.0), r.id))
            image, note, chosen = None, "no run of it has succeeded yet", None
            for run in candidates:
                directory = local_path(run.evaluation_uri, artifact_dir) if run.evaluation_uri else None
                gifs = sorted((directory / MEDIA_DIR).glob("*.gif")) if directory and directory.is_dir() else []
                if not gifs:
                    note = ("no rollout GIF in its evaluation artifact (evaluation.media_episodes 0, or a state-mode "
                            "evaluation made before state-mode media)"
                            if run.evaluation_uri is None or directory is not None else
                            f"the evaluation artifact lies outside this server's artifact root ({run.evaluation_uri})")
                    continue
                chosen, size = run, gifs[0].stat().st_size
                if size > MAX_GIF_BYTES:
                    note = f"{gifs[0].name} of run {run.id} is {size:,} bytes, too large to embed; see its artifact"
                    break
                image = Image(f"rollout-{planner}-{task}-run{run.id}.gif", "image/gif", gifs[0].read_bytes(),
                              f"{planner} on {task}, run {run.id} ({gifs[0].name}): each frame beside the goal image")
                note = (f"run {run.id} ({cell_label(run.spec)}), the best of {len(candidates)} succeeded run(s); "
                        f"{gifs[0].name}: each frame, the goal image beside it"
                        + (", and the level-2 sub-goal's nearest view" if planner == "hierarchical" else ""))
                break
            out.append(Rollout(planner, task, image, note, chosen.success if chosen else None,
                               provenance([chosen]) if chosen else None))
    return out


def probe_rows(runs: Sequence[RunFacts]) -> tuple[list[ProbeRow], list[str]]:
    """The energy diagnostics per model and planner (module doc), and the figures' names."""
    rows, seen = [], set()
    for run in runs:
        evaluate = run.jobs.get(Stage.evaluate)
        if not run.learned or not run.succeeded or evaluate is None or evaluate.id in seen:
            continue
        seen.add(evaluate.id)
        figures = {k: v for k, v in run.metrics.items() if _probe_figure(k) and not k.endswith(("_flat", "_hierarchical"))}
        source = "evaluation"
        if not figures:
            suffix = f"_{run.planner}"
            figures = {k.removesuffix(suffix): v for k, v in run.metrics.items() if _probe_figure(k) and k.endswith(suffix)}
            source = "training"
        if figures:
            model = cell_label(run.spec).split(" ", 2)[-1] + f" seed {run.seed}"
            rows.append(ProbeRow(model, run.planner, run.task, figures, source, provenance([run])))
    rows.sort(key=lambda r: (r.model, r.planner, r.task))
    columns = sorted({k for r in rows for k in r.figures})
    return rows, columns


def _probe_figure(key: str) -> bool:
    return key.startswith(PROBE_PREFIX) and key not in PROBE_SKIPPED
