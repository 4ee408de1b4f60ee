"""Reading spec documents: YAML or JSON text to a mapping, and the located error every spec reports.

YAML is read safely and without aliases, and NaN or infinities are refused (they are not JSON), so a
document means the same to every reader.
"""

from __future__ import annotations

import json
import math
from typing import Any, Literal

import yaml

from hjepa_core.configs.base import NUL, nesting_depth, nul_problem

MAX_DOCUMENT_DEPTH = 64  # a spec nests a few levels; far deeper is an attack on the recursive readers


class SpecError(ValueError):
    """A spec problem located at `loc` (a field path), e.g. ("grid", "model.stride")."""

    def __init__(self, loc: tuple[str | int, ...], message: str):
        super().__init__(f"{'.'.join(map(str, loc))}: {message}" if loc else message)
        self.loc = loc
        self.message = message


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
    if nesting_depth(data) > MAX_DOCUMENT_DEPTH:  # before anything walks it recursively
        raise SpecError(("body",), f"nested more than {MAX_DOCUMENT_DEPTH} levels deep")
    _refuse_non_finite(data, ())
    return data


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def _refuse_non_finite(value: Any, loc: tuple[str | int, ...]) -> None:
    """Non-finite numbers and NUL characters anywhere, located (neither can be stored as JSON text)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(("body", *loc), f"{value} is not a finite number")
    if isinstance(value, str) and NUL in value:
        raise SpecError(("body", *loc), nul_problem(value))
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise SpecError(("body", *loc), f"keys must be strings, got {key!r}")
            if NUL in key:
                raise SpecError(("body", *loc), f"key {key!r}: {nul_problem(key)}")
            _refuse_non_finite(item, (*loc, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            _refuse_non_finite(item, (*loc, index))
