"""Experiment and sweep specs: what a researcher submits, and the stage work it turns into.

An ExperimentSpec is one experiment without its seed; with a seed it is one run. It composes
the stage configs (env, data, model, ablations, train, planner, evaluation) and splits into
three stage specs, collect -> train -> evaluate (`stage_specs(seed)`). A stage's `key` is the
content hash of its name, its payload and its upstream keys: runs that share a collection
share one collect key, evaluations of one trained model share its train key.

A SweepSpec is a base ExperimentSpec, a grid over dotted field paths and a list of seeds;
`expand()` yields every (ExperimentSpec, seed) cell, each validated.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

import yaml
from pydantic import (
    BaseModel,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    field_serializer,
    field_validator,
    model_validator,
)

from hjepa_core.configs.base import StrictModel, canonical_json, content_hash
from hjepa_core.configs.data import CollectSpec, DataConfig
from hjepa_core.configs.env import EnvConfig
from hjepa_core.configs.evaluation import EvalConfig, EvalSpec
from hjepa_core.configs.model import AblationConfig, ModelConfig
from hjepa_core.configs.planner import LEARNED_KINDS, PlannerConfig
from hjepa_core.configs.seeds import MAX_RUN_SEED
from hjepa_core.configs.train import TrainConfig, TrainSpec

StageName = Literal["collect", "train", "evaluate"]
STAGES: tuple[StageName, ...] = ("collect", "train", "evaluate")
STAGE_KEY_LENGTH = 32  # hex chars of SHA-256: job identity across every sweep and owner

TaskName = Literal["reach", "push"]

MAX_NAME_LENGTH = 128
MAX_GRID_AXES = 16
MAX_GRID_VALUES = 1_000  # per axis; the service also caps the whole grid x seeds (its settings)
MAX_SEEDS = 1_000
MAX_PRIORITY = 100
MAX_CPUS = 1024
MAX_GPUS = 64
MAX_MEMORY_MB = 4 * 1024 * 1024  # 4 TiB


class Resources(StrictModel):
    """What one stage job asks of the cluster (Ray's num_cpus, num_gpus, memory)."""

    num_cpus: float = Field(1.0, ge=0, le=MAX_CPUS)
    num_gpus: float = Field(0.0, ge=0, le=MAX_GPUS, description="fractions share a GPU (Ray semantics)")
    memory_mb: int = Field(2048, ge=0, le=MAX_MEMORY_MB)


class StageResources(StrictModel):
    """Per-stage resources. Defaults fit the embedded CPU machine; set train.num_gpus on a GPU cluster."""

    collect: Resources = Field(default_factory=lambda: Resources(num_cpus=1, memory_mb=2048))
    train: Resources = Field(default_factory=lambda: Resources(num_cpus=2, memory_mb=4096))
    evaluate: Resources = Field(default_factory=lambda: Resources(num_cpus=1, memory_mb=2048))


class StageSpec(StrictModel):
    """One unit of stage work. Equal keys mean equal work, done once for every run that needs it."""

    stage: StageName
    key: str
    payload: dict[str, Any]
    depends_on: list[str] = Field(default_factory=list, description="keys of the upstream stages")
    resources: Resources = Field(default_factory=Resources)

    @classmethod
    def build(cls, stage: StageName, payload: dict[str, Any], depends_on: list[str] = (),
              resources: Resources | None = None) -> StageSpec:
        return cls(stage=stage, key=stage_key(stage, payload, list(depends_on)), payload=payload,
                   depends_on=list(depends_on), resources=resources or Resources())


def stage_key(stage: str, payload: dict[str, Any], depends_on: list[str]) -> str:
    """Content hash over the stage name, its payload and its upstream keys."""
    return content_hash({"stage": stage, "payload": payload, "depends_on": sorted(depends_on)},
                        length=STAGE_KEY_LENGTH)


class SpecError(ValueError):
    """A spec problem located at `loc` (a field path), e.g. ("grid", "model.stride")."""

    def __init__(self, loc: tuple[str | int, ...], message: str):
        super().__init__(f"{'.'.join(map(str, loc))}: {message}" if loc else message)
        self.loc = loc
        self.message = message


# -- the experiment -----------------------------------------------------------------------------

# Fields that exist in several configs but have one source: (target path) -> (source path).
# Giving a target explicitly with a different value is an error naming the source to set.
DERIVED_FIELDS: dict[tuple[str, str], tuple[str, ...]] = {
    ("env", "task"): ("task",),
    ("env", "episode_steps"): ("data", "episode_steps"),
    ("env", "image_size"): ("data", "image_size"),
    ("env", "obs_mode"): ("data", "obs_mode"),
    ("model", "image_size"): ("data", "image_size"),
    ("model", "obs_mode"): ("data", "obs_mode"),
}
_ENV_FIELDS_FROM_DATA = {target for (section, target), _ in DERIVED_FIELDS.items() if section == "env"}


def _plain(value: Any) -> Any:
    """A JSON-like copy of user input (nested configs given as objects become dicts)."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _source_value(data: dict[str, Any], source: tuple[str, ...]) -> Any:
    if source == ("task",):
        return data.get("task")
    section, name = source
    given = data.get(section)
    if isinstance(given, dict) and name in given:
        return given[name]
    if isinstance(given, BaseModel):
        return getattr(given, name)
    return DataConfig.model_fields[name].default


class ExperimentSpec(StrictModel):
    """One experiment (without its seed): the task and every stage's settings.

    `env.task` follows `task`; `env.{episode_steps, image_size, obs_mode}` and
    `model.{image_size, obs_mode}` follow `data`, so the collection, the network and the
    evaluation always agree. Set them at their source; a conflicting value is an error."""

    task: TaskName
    env: EnvConfig
    data: DataConfig = Field(default_factory=DataConfig)
    model: ModelConfig = Field(default_factory=ModelConfig)
    ablations: AblationConfig = Field(default_factory=AblationConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    evaluation: EvalConfig = Field(default_factory=EvalConfig)
    resources: StageResources = Field(default_factory=StageResources)

    _input: dict[str, Any] | None = PrivateAttr(default=None)

    @model_validator(mode="wrap")
    @classmethod
    def _remember_input(cls, data: Any, handler: Any) -> ExperimentSpec:
        """Keep the input as written: a sweep applies its grid to it (not to the filled-in
        values), so `model.preset` or `model.levels` can vary with the sizes following."""
        spec = handler(data)
        if isinstance(data, dict):
            spec._input = _plain(data)
        return spec

    @model_validator(mode="before")
    @classmethod
    def _derive_shared_fields(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for (section, name), source in DERIVED_FIELDS.items():
            value = _source_value(data, source)
            if source == ("task",) and value not in get_args(TaskName):
                continue  # a missing or unknown task is reported by the field itself
            target = data.get(section)
            target = _plain(target) if target is not None else {}
            if not isinstance(target, dict):
                continue  # reported by the field's own validation
            if name in target and target[name] != value:
                raise ValueError(f"{section}.{name} follows {'.'.join(source)} ({value!r}); "
                                 f"set {'.'.join(source)} instead of {section}.{name}={target[name]!r}")
            data[section] = {**target, name: value}
        return data

    def __eq__(self, other: object) -> bool:
        """Equal values are equal specs, however they were written."""
        if not isinstance(other, ExperimentSpec):
            return NotImplemented
        return self.__dict__ == other.__dict__

    __hash__ = None  # mutable, like every config

    @property
    def learned(self) -> bool:
        """Whether the planner uses a trained world model (baselines need no data or training)."""
        return self.planner.kind in LEARNED_KINDS

    def collect_spec(self) -> CollectSpec:
        overrides = self.env.model_dump(exclude={"task"} | _ENV_FIELDS_FROM_DATA)
        return self.data.collect_spec(self.task, **overrides)

    def train_spec(self, seed: int) -> TrainSpec:
        return TrainSpec(model=self.model, ablations=self.ablations, train=self.train,
                         data_fraction=self.data.fraction, seed=seed)

    def eval_spec(self, seed: int) -> EvalSpec:
        return EvalSpec(env=self.env, planner=self.planner, evaluation=self.evaluation, seed=seed)

    def stage_specs(self, seed: int) -> list[StageSpec]:
        """The run's stage work, in order: collect -> train -> evaluate. A baseline planner
        (mpc, oracle, random) needs neither data nor a model: just evaluate."""
        return self.stage_specs_by_seed([seed])[seed]

    def stage_specs_by_seed(self, seeds: list[int]) -> dict[int, list[StageSpec]]:
        """`stage_specs` for several seeds at once (the collection, shared by all, is built once)."""
        for index, seed in enumerate(seeds):
            _check_seed(seed, ("seeds", index))
        out: dict[int, list[StageSpec]] = {}
        collect = None
        if self.learned:
            collect = StageSpec.build("collect", self.collect_spec().model_dump(mode="json"), [],
                                      self.resources.collect)
        for seed in seeds:
            evaluate_payload = self.eval_spec(seed).model_dump(mode="json")
            if collect is None:
                out[seed] = [StageSpec.build("evaluate", evaluate_payload, [], self.resources.evaluate)]
                continue
            train = StageSpec.build("train", self.train_spec(seed).model_dump(mode="json"), [collect.key],
                                    self.resources.train)
            evaluate = StageSpec.build("evaluate", evaluate_payload, [train.key], self.resources.evaluate)
            out[seed] = [collect, train, evaluate]
        return out

    def input_dict(self) -> dict[str, Any]:
        """The spec as written (for applying overrides); the full values if it was changed since."""
        if self._input is not None and ExperimentSpec.model_validate(self._input) == self:
            return copy.deepcopy(self._input)
        full = self.model_dump(mode="json")
        for section, name in DERIVED_FIELDS:
            full[section].pop(name, None)
        return full


def _check_seed(seed: Any, loc: tuple[str | int, ...]) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_RUN_SEED:
        raise SpecError(loc, f"a run seed must be an integer in [0, {MAX_RUN_SEED}], got {seed!r}")


# -- sweeps -------------------------------------------------------------------------------------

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


class _NoAliasLoader(yaml.SafeLoader):
    """Safe YAML without aliases: `*ref` could expand a small file into a huge document."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, "YAML aliases (*name) are not accepted in specs",
                                              event.start_mark)
        return super().compose_node(parent, index)


def parse_document(text: str | bytes, fmt: Literal["yaml", "json"] | None = None) -> dict[str, Any]:
    """A mapping from YAML or JSON text; NaN and infinities are refused (they are not JSON)."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as error:
            raise SpecError(("body",), f"not UTF-8 text: {error}") from None
    if fmt is None:
        fmt = "json" if text.lstrip().startswith(("{", "[")) else "yaml"
    try:
        if fmt == "json":
            data = json.loads(text, parse_constant=_refuse_constant)
        else:
            data = yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader subclass
    except json.JSONDecodeError as error:
        raise SpecError(("body",), f"malformed JSON at line {error.lineno} column {error.colno}: {error.msg}") from None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
        where = f" at line {mark.line + 1} column {mark.column + 1}" if mark else ""
        problem = getattr(error, "problem", None) or str(error)
        raise SpecError(("body",), f"malformed YAML{where}: {problem}") from None
    except (RecursionError, ValueError) as error:
        raise SpecError(("body",), f"malformed {fmt.upper()}: {error}") from None
    if not isinstance(data, dict):
        raise SpecError(("body",), f"expected a mapping at the top level, got {type(data).__name__}")
    _refuse_non_finite(data, ())
    return data


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def _refuse_non_finite(value: Any, loc: tuple[str | int, ...]) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(("body", *loc), f"{value} is not a finite number")
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise SpecError(("body", *loc), f"keys must be strings, got {key!r}")
            _refuse_non_finite(item, (*loc, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            _refuse_non_finite(item, (*loc, index))
