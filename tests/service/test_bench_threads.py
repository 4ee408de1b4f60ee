"""The service benchmark's CPU accounting: by thread of the service (service_cpu_s_by_thread) and by
process name (worker_cpu_s, Ray's `ray::` workers)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

from benchmarks.service import process_cpu, process_cpu_since, thread_cpu, thread_cpu_since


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


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="per-process CPU comes from Linux's /proc")
def test_cpu_of_processes_is_counted_by_name_prefix():
    burn = "import time\nend = time.process_time() + 0.3\nwhile time.process_time() < end: pass\ntime.sleep(30)"
    name = f"hjepa-burn-{os.getpid()}"[:15]  # the kernel keeps 15 characters of a process's name
    before = process_cpu(name)
    child = subprocess.Popen([sys.executable, "-c", f"import ctypes\nctypes.CDLL(None).prctl(15, b'{name}')\n" + burn])
    try:
        deadline = time.monotonic() + 30
        while process_cpu(name).get(child.pid, 0.0) < 0.25 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert process_cpu_since(before, name) >= 0.25
        assert process_cpu_since(before, "no-such-process") == 0.0
    finally:
        child.kill()
        child.wait()
