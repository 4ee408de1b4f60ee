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
