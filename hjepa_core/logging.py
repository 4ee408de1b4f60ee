"""The small logger interface stages report through. hjepa_core never imports MLflow: the
workers package routes these calls to the run's MLflow run (and SQL); locally they go to
memory, stdout or a JSONL file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Protocol


class MetricLogger(Protocol):
    def log_metrics(self, metrics: dict[str, float], step: int) -> None: ...

    def log_artifact(self, path: Path, name: str | None = None) -> None: ...


class NullLogger:
    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        pass

    def log_artifact(self, path: Path, name: str | None = None) -> None:
        pass


class MemoryLogger:
    """Keeps every record; tests and notebooks read `.records` and `.artifacts`."""

    def __init__(self) -> None:
        self.records: list[tuple[int, dict[str, float]]] = []
        self.artifacts: list[tuple[Path, str | None]] = []

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        self.records.append((step, {k: float(v) for k, v in metrics.items()}))

    def log_artifact(self, path: Path, name: str | None = None) -> None:
        self.artifacts.append((Path(path), name))

    def series(self, key: str) -> list[tuple[int, float]]:
        return [(s, m[key]) for s, m in self.records if key in m]


class JsonlLogger:
    """Appends one JSON line per call; survives a crash up to the last flushed line."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps({"step": step, "metrics": {k: float(v) for k, v in metrics.items()}}) + "\n")

    def log_artifact(self, path: Path, name: str | None = None) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps({"artifact": str(path), "name": name}) + "\n")
