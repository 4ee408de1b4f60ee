"""Shipped studies: sets of sweep files submitted together at a chosen scale (`hjepa study`).

The paper's study is `examples/paper/`: one file per table of the paper (`table*.yaml`), each holding
`sweeps:` (one or more sweep documents written with only what the table varies), and `scales.yaml`,
one block per scale (`cpu`, `paper`) with the seeds and the base every sweep shares. A sweep at scale S
is the scale's block, merged with the sweep document, merged with the sweep's own `scales.S` overlay
(mappings merge key by key; a list or a value replaces the one below it), named `NAME-S` and tagged with
the study `paper-cpu` (cpu) or `paper` (paper). A sweep with `only_at: [S, ...]` is left out at other
scales. Since every table takes its data, model and train
blocks from one place, the runs tables have in common are one piece of stage work each: runs with
the same collection share one collect job and runs of the same model and seed one train job, by the
stage keys (`ExperimentSpec.stage_specs_by_seed`). `distinct_jobs` counts them as the service will.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hjepa_core.configs.documents import SpecError, parse_document
from hjepa_core.configs.sweep import SweepSpec

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
STUDIES: dict[str, Path] = {"paper": EXAMPLES / "paper"}
SCALES_FILE = "scales.yaml"
SCALES = ("cpu", "paper")
STUDY_TAGS = {("paper", "cpu"): "paper-cpu", ("paper", "paper"): "paper"}


@dataclass(frozen=True)
class StudySweep:
    """One sweep of a study at one scale: the file it comes from, the document sent, and its spec."""

    path: Path
    table: str
    document: dict[str, Any]
    spec: SweepSpec

    @property
    def text(self) -> str:
        """The body submitted (JSON: the resolved document)."""
        return json.dumps(self.document, sort_keys=True)

    def idempotency_key(self) -> str:
        """Same document, same key: submitting the study again shows the same sweeps."""
        return f"study:{self.spec.study}:{self.spec.name}:{hashlib.sha256(self.text.encode()).hexdigest()[:16]}"


def merge(below: Any, above: Any) -> Any:
    """`above` over `below`: mappings merge key by key, anything else is replaced whole."""
    if isinstance(below, dict) and isinstance(above, dict):
        out = copy.deepcopy(below)
        for key, value in above.items():
            out[key] = merge(out.get(key), value) if key in out else copy.deepcopy(value)
        return out
    return copy.deepcopy(above)


def study_tag(study: str, scale: str) -> str:
    return STUDY_TAGS.get((study, scale), f"{study}-{scale}")


def _read(path: Path) -> Any:
    return parse_document(path.read_bytes(), "yaml")


def load_study(study: str, scale: str, folder: Path | None = None) -> list[StudySweep]:
    """Every sweep of a study at `scale`, in file order (Table I first), validated as SweepSpecs."""
    folder = folder or STUDIES[study]
    scales = _read(folder / SCALES_FILE)
    if not isinstance(scales, dict) or scale not in scales:
        raise SpecError(("scale",), f"{folder / SCALES_FILE} has no scale {scale!r} (scales: {sorted(scales or {})})")
    tag = study_tag(study, scale)
    out = []
    for path in sorted(folder.glob("table*.yaml")):
        document = _read(path)
        for index, sweep in enumerate(document.get("sweeps", [])):
            sweep = dict(sweep)
            overlays = sweep.pop("scales", {}) or {}
            only = sweep.pop("only_at", None)
            if only is not None and scale not in only:
                continue
            resolved = merge(merge(scales[scale], sweep), overlays.get(scale, {}))
            resolved["name"] = f"{sweep['name']}-{scale}"
            resolved["study"] = tag
            try:
                spec = SweepSpec.model_validate(resolved)
            except Exception as error:
                raise SpecError(("sweeps", index), f"{path.name}, sweep {sweep.get('name')!r} at scale "
                                                   f"{scale}: {error}") from error
            out.append(StudySweep(path, str(document.get("table", "")), resolved, spec))
    return out


def distinct_jobs(sweeps: list[StudySweep]) -> dict[str, int]:
    """Distinct stage jobs by stage over all the sweeps' runs (shared work counted once)."""
    keys: dict[str, set[str]] = defaultdict(set)
    for sweep in sweeps:
        for _, spec in sweep.spec.cells():
            for stages in spec.stage_specs_by_seed(list(sweep.spec.seeds)).values():
                for stage in stages:
                    keys[stage.stage].add(stage.key)
    return {stage: len(found) for stage, found in keys.items()}
