"""The base every config derives from: unknown fields rejected, canonical JSON, content hash."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from pydantic import BaseModel, ConfigDict, field_validator

NUL = "\x00"


def nul_problem(value: Any) -> str | None:
    """Why `value` (a string, or strings nested in lists and mappings) cannot be stored, or None.

    NUL is refused everywhere: the stores specs and labels go to (PostgreSQL text and JSONB, file
    names) cannot hold it, so accepting it would fail later, far from the field that carried it."""
    if isinstance(value, str):
        return f"NUL characters are not allowed (at index {value.index(NUL)})" if NUL in value else None
    if isinstance(value, dict):
        items = [*value.keys(), *value.values()]
    elif isinstance(value, list | tuple | set | frozenset):
        items = list(value)
    else:
        return None  # numbers, and nested models (they check their own fields)
    return next((p for p in map(nul_problem, items) if p), None)


class NoNulText(BaseModel):
    """A model whose text fields (at any depth) refuse NUL, with the field named in the error."""

    @field_validator("*", mode="after")
    @classmethod
    def _no_nul(cls, value: Any) -> Any:
        problem = nul_problem(value)
        if problem:
            raise ValueError(problem)
        return value


class StrictModel(NoNulText):
    """A config: unknown fields are an error, values are validated on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)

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
