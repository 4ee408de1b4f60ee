"""Sweep specs: a base ExperimentSpec, a grid over dotted field paths and a list of seeds.

`SweepSpec.expand()` yields every (ExperimentSpec, seed) cell, each validated; the grid applies to
the base as written, so `model.preset` or `model.levels` can vary with the sizes following.
"""

from __future__ import annotations

import copy
import itertools
import math
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, Field, ValidationError, ValidationInfo, field_serializer, field_validator

from hjepa_core.configs.base import StrictModel, canonical_json, nesting_depth
from hjepa_core.configs.documents import SpecError, parse_document
from hjepa_core.configs.experiment import ExperimentSpec
from hjepa_core.configs.seeds import MAX_RUN_SEED

MAX_NAME_LENGTH = 128
MAX_GRID_AXES = 16
MAX_GRID_VALUES = 1_000  # per axis; the service also caps the whole grid x seeds (its settings)
MAX_SEEDS = 1_000
MAX_GRID_VALUE_DEPTH = 16  # lists/mappings inside one grid value; no spec field nests deeper than a few
MAX_PRIORITY = 100

Seed = Annotated[int, Field(ge=0, le=MAX_RUN_SEED, strict=True)]


def field_path_error(path: str) -> str | None:
    """Why `path` names no field of ExperimentSpec (None if it does). Paths descend into
    nested configs only; a value that is a list or mapping is replaced whole."""
    model: type[BaseModel] | None = ExperimentSpec
    parts = path.split(".")
    for depth, part in enumerate(parts):
        if model is None:
            return f"{'.'.join(parts[:depth])} is a value, not a config with field {part!r}"
        if part not in model.model_fields:
            where = ".".join(parts[:depth]) or "the experiment spec"
            known = ", ".join(model.model_fields)
            return f"{where} has no field {part!r} (fields: {known})"
        model = _config_type(model.model_fields[part].annotation)
    return None


def _config_type(annotation: Any) -> type[BaseModel] | None:
    candidates = [annotation, *get_args(annotation)]
    return next((c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)), None)


def set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set a dotted field path in a nested dict, creating sections as needed."""
    *sections, name = path.split(".")
    for section in sections:
        nested = data.get(section)
        data[section] = nested = dict(nested) if isinstance(nested, dict) else {}
        data = nested
    data[name] = copy.deepcopy(value)


def _first_error(error: ValidationError) -> str:
    detail = error.errors(include_url=False)[0]
    where = ".".join(str(p) for p in detail["loc"])
    return f"{where}: {detail['msg']}" if where else detail["msg"]


class SweepSpec(StrictModel):
    """A base experiment, a grid over dotted field paths and a list of seeds.

    Runs = every combination of grid values (in the grid's order) x every seed."""

    name: str = Field(min_length=1, max_length=MAX_NAME_LENGTH)
    base: ExperimentSpec
    grid: dict[str, list[Any]] = Field(default_factory=dict, max_length=MAX_GRID_AXES,
                                       description="field path -> the values it takes")
    seeds: list[Seed] = Field(default_factory=lambda: [0], min_length=1, max_length=MAX_SEEDS)
    priority: int = Field(0, ge=-MAX_PRIORITY, le=MAX_PRIORITY, description="scheduling only: higher runs first")
    study: str | None = Field(None, min_length=1, max_length=MAX_NAME_LENGTH,
                              description="the study this sweep belongs to, shared by the sweeps submitted together "
                                          "(`hjepa demo` sets one): a tag on the sweep's MLflow experiment and runs")

    @field_serializer("base")
    def _base_as_written(self, base: ExperimentSpec) -> dict[str, Any]:
        """A sweep is stored with its base as written, so it re-expands to the same runs."""
        return base.input_dict()

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, seeds: list[int]) -> list[int]:
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        if repeated:
            raise ValueError(f"seeds must be distinct; repeated: {repeated}")
        return seeds

    @field_validator("grid")
    @classmethod
    def _check_grid(cls, grid: dict[str, list[Any]], info: ValidationInfo) -> dict[str, list[Any]]:
        """Every path names a field and every value is valid on its own (cells are checked whole
        by `expand`). Cheap: one validation per value, not per cell."""
        base: ExperimentSpec | None = info.data.get("base")
        written = base.input_dict() if base is not None else None
        for path, values in grid.items():
            problem = field_path_error(path)
            if problem:
                raise ValueError(f"{path}: unknown field path: {problem}")
            if not 1 <= len(values) <= MAX_GRID_VALUES:
                raise ValueError(f"{path}: needs 1 to {MAX_GRID_VALUES} values, got {len(values)}")
            for index, value in enumerate(values):  # before anything recurses into the values
                if nesting_depth(value) > MAX_GRID_VALUE_DEPTH:
                    raise ValueError(f"{path}[{index}]: nested more than {MAX_GRID_VALUE_DEPTH} levels deep")
            seen = [canonical_json(v) for v in values]
            if len(set(seen)) != len(seen):
                raise ValueError(f"{path}: values must be distinct, got {values}")
            if written is None:
                continue  # the base is invalid and reported on its own
            for index, value in enumerate(values):
                data = copy.deepcopy(written)
                set_path(data, path, value)
                try:
                    ExperimentSpec.model_validate(data)
                except ValidationError as error:
                    raise ValueError(f"{path}[{index}] = {value!r}: {_first_error(error)}") from None
        return grid

    @property
    def size(self) -> int:
        """Runs this sweep expands to (known before expanding)."""
        return math.prod(len(v) for v in self.grid.values()) * len(self.seeds)

    def cells(self) -> list[tuple[dict[str, Any], ExperimentSpec]]:
        """Every grid combination as (its values by path, the validated spec)."""
        paths = list(self.grid)
        base = self.base.input_dict()
        out = []
        for values in itertools.product(*(self.grid[p] for p in paths)):
            params = dict(zip(paths, values, strict=True))
            data = copy.deepcopy(base)
            for path, value in params.items():
                set_path(data, path, value)
            try:
                out.append((params, ExperimentSpec.model_validate(data)))
            except ValidationError as error:
                cell = ", ".join(f"{p}={v!r}" for p, v in params.items())
                raise SpecError(("grid",), f"cell ({cell}): {_first_error(error)}") from None
        return out

    def expand(self) -> list[tuple[ExperimentSpec, int]]:
        """Every (ExperimentSpec, seed) run, cells in grid order, seeds innermost."""
        return [(spec, seed) for _, spec in self.cells() for seed in self.seeds]

    # -- reading sweep files --------------------------------------------------------------------
    @classmethod
    def from_text(cls, text: str | bytes, fmt: Literal["yaml", "json"] | None = None) -> SweepSpec:
        """Parse YAML or JSON (pydantic's ValidationError for bad fields, SpecError for bad syntax)."""
        return cls.model_validate(parse_document(text, fmt))

    @classmethod
    def from_file(cls, path: str | Path) -> SweepSpec:
        path = Path(path)
        fmt = "json" if path.suffix.lower() == ".json" else "yaml"
        return cls.from_text(path.read_bytes(), fmt)

