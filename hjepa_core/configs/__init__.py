"""Typed configs (pydantic). One module per area; defaults come from the paper's Table VII."""

from hjepa_core.configs.base import StrictModel, canonical_json, content_hash

__all__ = ["StrictModel", "canonical_json", "content_hash"]
