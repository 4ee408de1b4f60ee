"""The base every config derives from: unknown fields rejected, canonical JSON, content hash."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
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
