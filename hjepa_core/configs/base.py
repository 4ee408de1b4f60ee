"""The base every config derives from: unknown fields rejected, canonical JSON, content hash."""

from __future__ import annotations

import functools
import hashlib
import json
import types
from typing import Annotated, Any, ClassVar, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator

NUL = "\x00"


def nul_problem(value: Any) -> str | None:
    """Why `value` (a string, or strings nested in lists and mappings) cannot be stored, or None.

    NUL is refused everywhere: the stores specs and labels go to (PostgreSQL text and JSONB, file
    names) cannot hold it, so accepting it would fail later, far from the field that carried it.
    Walks without recursion, so a deeply nested value cannot overflow the stack here."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, str) and NUL in item:
            return f"NUL characters are not allowed (at index {item.index(NUL)})"
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list | tuple | set | frozenset):
            stack.extend(item)  # numbers, and nested models (they check their own fields), pass
    return None


def nesting_depth(value: Any) -> int:
    """How deeply lists and mappings nest in `value` (a scalar is 0), without recursion, so that
    an absurdly deep value is measured rather than overflowing the stack."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            item = list(item.values())
        if isinstance(item, list | tuple):
            deepest = max(deepest, depth + 1)
            stack.extend((child, depth + 1) for child in item)
    return deepest


class NoNulText(BaseModel):
    """A model whose text fields (at any depth) refuse NUL, with the field named in the error.

    `nul_checked_fields` names fields whose content was already checked where it came from (a
    payload built from a validated spec): walking them again on every construction cost a third of
    a 1,000-run sweep's submission."""

    nul_checked_fields: ClassVar[frozenset[str]] = frozenset()

    @field_validator("*", mode="after")
    @classmethod
    def _no_nul(cls, value: Any, info: ValidationInfo) -> Any:
        # This runs on every field of every config: most values hold no text, so skip them first.
        if isinstance(value, TEXTLESS) or info.field_name in cls.nul_checked_fields:
            return value
        problem = nul_problem(value)
        if problem:
            raise ValueError(problem)
        return value


SCALARS = {bool: "a boolean", int: "an integer", float: "a number"}
TEXTLESS = (int, float, type(None), BaseModel)  # values that hold no text of their own (bool is an int)


def _bare(annotation: Any) -> Any:
    return get_args(annotation)[0] if get_origin(annotation) is Annotated else annotation


def scalar_kinds(annotation: Any) -> set[type] | None:
    """The scalar types (bool, int, float) a field holds, None allowed; None if it holds anything else."""
    annotation = _bare(annotation)
    args = get_args(annotation) if get_origin(annotation) in (Union, types.UnionType) else (annotation,)
    kinds = {_bare(a) for a in args} - {type(None)}
    return kinds if kinds and kinds <= SCALARS.keys() else None


@functools.cache
def field_scalar_kinds(model: type[BaseModel], name: str) -> frozenset[type] | None:
    """`scalar_kinds` of a model's field, worked out once per field (it runs on every validation)."""
    kinds = scalar_kinds(model.model_fields[name].annotation)
    return frozenset(kinds) if kinds else None


def scalar_problem(value: Any, kinds: set[type] | frozenset[type]) -> str | None:
    """Why `value` is not one of `kinds` as written: no string for a number, no boolean for a number
    and no number for a boolean (pydantic's lax mode would turn "4" into 4 and true into 1)."""
    wanted = " or ".join(SCALARS[k] for k in SCALARS if k in kinds)
    if isinstance(value, str):
        return f"expected {wanted}, got the string {value!r}"
    if isinstance(value, bool):
        return None if bool in kinds else f"expected {wanted}, got a boolean"
    if isinstance(value, int | float) and kinds == {bool}:
        return f"expected a boolean, got {value!r}"
    return None  # None, and the other types, are pydantic's to judge


class StrictModel(NoNulText):
    """A config: unknown fields are an error, values are validated on assignment too, and numbers and
    booleans must be written as such ("steps": "4" or true is an error, not 4 or 1). Only scalar
    fields are checked here; a list's items are their field's own business (e.g. seeds)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)

    @field_validator("*", mode="before")
    @classmethod
    def _strict_scalars(cls, value: Any, info: ValidationInfo) -> Any:
        kinds = field_scalar_kinds(cls, info.field_name)
        problem = kinds and scalar_problem(value, kinds)
        if problem:
            raise ValueError(problem)
        return value

    def canonical_json(self) -> str:
        return canonical_json(self)

    def content_hash(self) -> str:
        return content_hash(self)


def canonical_json(obj: Any) -> str:
    """Sorted keys, no whitespace: two equal configs always give the same string."""
    if isinstance(obj, BaseModel):
        obj = obj.model_dump(mode="json")
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def content_hash(obj: Any, length: int = 16) -> str:
    """SHA-256 of the canonical JSON, shortened; identifies datasets, checkpoints and jobs."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:length]
