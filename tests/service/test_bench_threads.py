"""The service benchmark's CPU split by thread (what its JSON reports as service_cpu_s_by_thread)."""

from __future__ import annotations

import os
import threading
import time

import pytest

from benchmarks.service import thread_cpu, thread_cpu_since


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="per-thread CPU comes from Linux's /proc")
def test_cpu_is_counted_under_the_busy_threads_group():
    done_burning, release = threading.Event(), threading.Event()

    def burn_then_wait() -> None:  # a thread's CPU is read while it lives
        end = time.thread_time() + 0.3
        while time.thread_time() < end:
            pass
        done_burning.set()
        release.wait(30)

    before = thread_cpu()
    busy = threading.Thread(target=burn_then_wait, name="hjepa-tracking_0")
    busy.start()
    try:
        assert done_burning.wait(30)
        time.sleep(0.05)  # /proc counts in clock ticks
        split = thread_cpu_since(before)
    finally:
        release.set()
        busy.join()
    assert split["mlflow_tracking"] >= 0.25
    assert split.get("scheduler", 0.0) < 0.1 and split.get("benchmark", 0.0) < 0.2  # the waiting main thread
