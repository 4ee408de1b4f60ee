"""The MLflow metric logger of a running stage: `MlflowMetricLogger`, the
`hjepa_core.logging.MetricLogger` interface over one or more MLflow runs, batched with
`MlflowClient.log_batch` and buffered while the server is unreachable (see the class)."""

from __future__ import annotations

import functools
import itertools
import logging
import shutil
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from mlflow.entities import Metric, RunTag
from mlflow.exceptions import MlflowException

from workers.tracking import MAX_METRICS_PER_BATCH, MAX_PARAMS_PER_BATCH, client_for, fail_fast_http

log = logging.getLogger(__name__)

# MLflow error codes that retrying cannot fix (everything else, e.g. a refused connection, is transient).
PERMANENT_ERRORS = {"INVALID_PARAMETER_VALUE", "RESOURCE_DOES_NOT_EXIST", "INVALID_STATE", "BAD_REQUEST"}


class MlflowMetricLogger:
    """A MetricLogger that writes into one or more MLflow runs, batched and failure-tolerant.

    `log_metrics` only appends to a buffer; a background thread sends it with `log_batch` (at most
    1000 metrics per call) when a batch is full, every `flush_interval_s`, and on `flush`. When
    the server is unreachable the buffer keeps growing, up to `max_buffered` metrics per run (the
    oldest are dropped beyond that and counted in `dropped`), and the thread retries after a
    pause that doubles up to `retry_max_s`; so the job never fails because MLflow is down, and
    once the server answers again the logger catches up.

    Resuming: give it the run ids of existing MLflow runs (a retried job does). On its first
    contact with each run the logger reads the last step logged per metric and skips points at or
    before it, so a training job that resumes from a checkpoint does not log those steps twice.
    `resume=False` (the caller knows nothing of its own was logged before) skips that read.

    `namespace` renames each metric on its way to MLflow (a stage's logger is given
    `workers.metric_names.tracked_name` for its stage: `loss` -> `train/loss`); `last` keeps the
    names the stage reported.
    """

    def __init__(
        self,
        tracking_uri: str,
        run_ids: str | Iterable[str],
        *,
        batch_size: int = MAX_METRICS_PER_BATCH,
        flush_interval_s: float = 5.0,
        max_buffered: int = 200_000,
        retry_initial_s: float = 1.0,
        retry_max_s: float = 30.0,
        resume: bool = True,
        namespace: Callable[[str], str] | None = None,
    ) -> None:
        if not 1 <= batch_size <= MAX_METRICS_PER_BATCH:
            raise ValueError(f"batch_size must be in [1, {MAX_METRICS_PER_BATCH}], got {batch_size}")
        if max_buffered < batch_size:
            raise ValueError(f"max_buffered ({max_buffered}) must be at least batch_size ({batch_size})")
        fail_fast_http()
        self.tracking_uri = tracking_uri
        self.run_ids = [run_ids] if isinstance(run_ids, str) else list(dict.fromkeys(run_ids))
        if not self.run_ids:
            raise ValueError("run_ids must name at least one MLflow run")
        self.batch_size = batch_size
        self.flush_interval_s = flush_interval_s
        self.max_buffered = max_buffered
        self.retry_initial_s = retry_initial_s
        self.retry_max_s = retry_max_s
        self.resume = resume
        self.namespace = namespace
        self.last: dict[str, float] = {}  # the latest value of each metric, for the stage's result
        self.dropped = 0  # metrics lost to the buffer bound, refused by MLflow, or undelivered at close
        self.failed_attempts = 0
        self.last_error: str | None = None
        self._client = client_for(tracking_uri)
        self._metrics: dict[str, deque[Metric]] = {run_id: deque() for run_id in self.run_ids}
        self._ops: deque[Callable[[], object]] = deque()  # artifact uploads, one run each
        self._tags: dict[str, dict[str, str]] = {run_id: {} for run_id in self.run_ids}  # sent with the metrics
        self._resume_steps: dict[str, dict[str, int]] = {}  # run id -> metric -> last step before us
        self._logged_before: dict[str, set[str]] = {}  # run id -> metrics it had when we first looked
        self._cond = threading.Condition()
        self._closing = False
        self._flushing = 0  # callers waiting in flush()
        self._sending = False
        self._thread = threading.Thread(target=self._run, name="mlflow-metric-logger", daemon=True)
        self._thread.start()

    # MetricLogger interface -----------------------------------------------------------------

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        timestamp = int(time.time() * 1000)
        values = {k: float(v) for k, v in metrics.items()}
        with self._cond:
            self.last.update(values)
            named = {self.namespace(k): v for k, v in values.items()} if self.namespace else values
            for queue in self._metrics.values():
                queue.extend(Metric(k, v, timestamp, int(step)) for k, v in named.items())
                overflow = len(queue) - self.max_buffered
                if overflow > 0:
                    if self.dropped == 0:
                        log.warning("MLflow unreachable for long: buffer full, dropping the oldest metrics")
                    for _ in range(overflow):
                        queue.popleft()
                    self.dropped += overflow
            if self._full_batch():
                self._cond.notify_all()

    def log_artifact(self, path: Path, name: str | None = None) -> None:
        """Upload a file or directory; `name` is its path inside the run's artifacts (default: its
        own name at the top). The file must stay in place until the logger has flushed."""
        path = Path(path)
        self._queue_ops([functools.partial(self._upload, run_id, path, name) for run_id in self.run_ids])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Tag every run, e.g. `artifact.checkpoint = file:///...` (a link to an artifact too big to copy)."""
        with self._cond:  # they ride along with the run's next batch of metrics: one request, not two
            for pending in self._tags.values():
                pending.update({k: str(v) for k, v in tags.items()})
            self._cond.notify_all()

    def _queue_ops(self, ops: list[Callable[[], object]]) -> None:
        with self._cond:
            self._ops.extend(ops)
            self._cond.notify_all()

    # Control ---------------------------------------------------------------------------------

    @property
    def pending(self) -> int:
        """Metrics, uploads and tags not yet delivered."""
        with self._cond:
            return self._pending()

    def flush(self, timeout: float | None = 30.0) -> bool:
        """Send everything now and wait for it; False if `timeout` ran out first (the buffer is
        kept and delivery goes on in the background)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            self._flushing += 1
            self._cond.notify_all()
            try:
                while self._pending() or self._sending:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return False
                    self._cond.wait(timeout=remaining)
                return True
            finally:
                self._flushing -= 1

    def close(self, timeout: float | None = 30.0) -> bool:
        """Flush for at most `timeout` seconds and stop the thread. Returns True when everything
        was delivered; what was not is counted in `dropped` (a stage's final metrics also reach
        SQL through the task's result, so they are kept either way)."""
        delivered = self.flush(timeout)
        with self._cond:
            self._closing = True
            self.dropped += sum(len(q) for q in self._metrics.values())
            for queue in self._metrics.values():
                queue.clear()
            self._ops.clear()
            for pending in self._tags.values():
                pending.clear()
            self._cond.notify_all()
        self._thread.join(timeout=5.0)
        return delivered

    def __enter__(self) -> MlflowMetricLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # The sending thread (all `_` methods below expect the caller to hold `_cond` unless noted)

    def _pending(self) -> int:
        return sum(len(q) for q in self._metrics.values()) + len(self._ops) + sum(map(len, self._tags.values()))

    def _full_batch(self) -> bool:
        return any(len(q) >= self.batch_size for q in self._metrics.values())

    def _due(self, interval_ends: float) -> bool:
        if not self._pending():
            return False
        tags = any(self._tags.values())
        return bool(self._flushing or self._ops or tags or self._full_batch() or time.monotonic() >= interval_ends)

    def _run(self) -> None:
        pause = self.retry_initial_s
        retry_at = 0.0
        interval_ends = time.monotonic() + self.flush_interval_s
        while True:
            with self._cond:
                while not self._closing and not (self._due(interval_ends) and time.monotonic() >= retry_at):
                    wake_at = max(retry_at, interval_ends if self._pending() else time.monotonic() + 60)
                    self._cond.wait(timeout=max(0.01, wake_at - time.monotonic()))
                if self._closing:
                    return
                self._sending = True
            try:
                self._send_some()
                pause, retry_at = self.retry_initial_s, 0.0
            except Exception as e:  # unreachable server, locked sqlite, 5xx: keep the buffer, retry later
                retry_at, pause = time.monotonic() + pause, min(pause * 2, self.retry_max_s)
                with self._cond:
                    self.failed_attempts += 1
                    self.last_error = f"{type(e).__name__}: {e}"[:500]
                if self.failed_attempts == 1:
                    log.warning("MLflow logging failed; buffering and retrying: %s", self.last_error)
            finally:
                with self._cond:
                    self._sending = False
                    if not self._full_batch():
                        interval_ends = time.monotonic() + self.flush_interval_s
                    self._cond.notify_all()

    def _send_some(self) -> None:
        """Send every run one batch of metrics with its pending tags, then the queued uploads
        (without the lock held). Raises on a transient error; what was not sent stays queued."""
        for run_id, queue in self._metrics.items():
            with self._cond:
                batch = list(itertools.islice(queue, self.batch_size))
                tags = dict(itertools.islice(self._tags[run_id].items(), MAX_PARAMS_PER_BATCH))
            if not batch and not tags:
                continue
            skip = self._steps_logged_before(run_id, {m.key for m in batch}) if batch else {}
            fresh = [m for m in batch if m.step > skip.get(m.key, -1)]
            if fresh or tags:
                run_tags = [RunTag(k, v) for k, v in tags.items()]
                self._deliver(lambda: self._client.log_batch(run_id, metrics=fresh, tags=run_tags), len(fresh))
            with self._cond:  # the batch is still the queue's head, unless the bound dropped some of it
                for metric in batch:
                    if queue and queue[0] is metric:
                        queue.popleft()
                pending = self._tags[run_id]
                for key, value in tags.items():
                    if pending.get(key) == value:  # not set again meanwhile
                        del pending[key]
        while True:
            with self._cond:
                if not self._ops:
                    return
                op = self._ops[0]
            self._deliver(op, 0)
            with self._cond:
                self._ops.popleft()

    def _deliver(self, call: Callable[[], object], count: int) -> None:
        """Make one MLflow call; a request MLflow refuses as invalid is dropped, not retried."""
        try:
            call()
        except MlflowException as e:
            if e.error_code not in PERMANENT_ERRORS:
                raise
            with self._cond:
                self.dropped += count
                self.last_error = f"{type(e).__name__}: {e}"[:500]
            log.error("MLflow refused a logging request; dropped it: %s", e)
        except FileNotFoundError as e:
            log.error("artifact vanished before its upload; skipped: %s", e)

    def _steps_logged_before(self, run_id: str, keys: set[str]) -> dict[str, int]:
        """The last step logged to the run before us, per metric of `keys` (-1: none). Reads the
        run once, and a metric's history only if that metric was logged before (a resumed job):
        a later stage of the same run logs other metrics and reads no history at all."""
        if not self.resume:
            return {}
        if run_id not in self._resume_steps:
            self._logged_before[run_id] = set(self._client.get_run(run_id).data.metrics)  # may raise: retried
            self._resume_steps[run_id] = {}
        known = self._resume_steps[run_id]
        for key in keys - known.keys():
            history = self._client.get_metric_history(run_id, key) if key in self._logged_before[run_id] else []
            known[key] = max((m.step for m in history), default=-1)
        return known

    def _upload(self, run_id: str, path: Path, name: str | None) -> None:
        name = name or path.name
        if path.is_dir():
            self._client.log_artifacts(run_id, str(path), artifact_path=name)
            return
        folder, _, filename = name.rpartition("/")
        if filename == path.name:
            self._client.log_artifact(run_id, str(path), artifact_path=folder or None)
            return
        with tempfile.TemporaryDirectory() as tmp:  # MLflow keeps a file's own name: copy it first
            renamed = Path(tmp) / filename
            shutil.copyfile(path, renamed)
            self._client.log_artifact(run_id, str(renamed), artifact_path=folder or None)
