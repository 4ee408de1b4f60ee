"""Connecting to Ray: a local Ray by default, a cluster when given its address.

    init_ray()                      # embedded: ray.init(num_cpus=os.cpu_count(), include_dashboard=False)
    init_ray("ray-head:6379")       # a cluster (also: the RAY_ADDRESS environment variable)

Idempotent: a process already connected keeps its connection.
"""

from __future__ import annotations

import os
import signal
import threading

import ray

ADDRESS_ENV = "RAY_ADDRESS"
NAMESPACE = "hjepa"
# Stage code renders MuJoCo headless; a worker without a display needs EGL (tests/conftest.py agrees).
WORKER_ENV = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def init_ray(address: str | None = None, num_cpus: int | None = None, **kwargs) -> dict:
    """Connect this process to Ray once and return `ray.cluster_resources()`.

    `address` (or RAY_ADDRESS) names an existing cluster; without one a local Ray starts with
    `num_cpus` CPUs (default: all of the host's) and no dashboard. Extra keyword arguments go
    to `ray.init` (e.g. `object_store_memory`)."""
    if not ray.is_initialized():
        # ray.init replaces the process's SIGTERM handler with one that exits on the spot, from
        # wherever the main thread is (a server mid-request: a traceback, no graceful shutdown).
        # The process keeps its own: uvicorn's graceful shutdown, or the CLI's clean exit.
        in_main_thread = threading.current_thread() is threading.main_thread()
        previous = signal.getsignal(signal.SIGTERM) if in_main_thread else None
        address = address or os.environ.get(ADDRESS_ENV) or None
        runtime_env = {"env_vars": dict(WORKER_ENV)}
        if address:
            ray.init(address=address, namespace=NAMESPACE, runtime_env=runtime_env, **kwargs)
        else:
            ray.init(
                address="local",  # never attach by surprise to a `ray start` cluster found on this host
                num_cpus=num_cpus or os.cpu_count(),
                include_dashboard=False,
                namespace=NAMESPACE,
                runtime_env=runtime_env,
                **kwargs,
            )
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return ray.cluster_resources()


def shutdown_ray() -> None:
    if ray.is_initialized():
        ray.shutdown()
