"""URIs that every process reads the same way, whatever its working directory.

The service's settings may name a local MLflow store or the artifact root relative to where it was
started; Ray workers start elsewhere, so the scheduler (and anything that opens the same store
beside it: fits, the demo's hint) hands on the absolute form.
"""

from __future__ import annotations

from pathlib import Path

SQLITE_PREFIX = "sqlite:///"


def absolute_uri(uri: str) -> str:
    """Relative SQLite paths and plain folders become absolute; any other URI is returned as is."""
    if uri.startswith(SQLITE_PREFIX):
        return SQLITE_PREFIX + Path(uri.removeprefix(SQLITE_PREFIX)).resolve().as_posix()
    if "://" not in uri:
        return Path(uri).resolve().as_uri()
    return uri
