"""How many CPU threads one job uses: torch's intra-op threads and, through
`torch.get_num_threads()`, the nearest-point pool of solver.nearest.

Two jobs that each start a team of threads for every core of the machine put
twice as many busy threads as cores on the CPU; OpenMP teams then spin on
cores that another job holds, and a step costs several times what it costs
alone, not twice. A job should use the cores it owns: the cores this process
may run on, divided by the jobs that run at once on them.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch


def available_cores() -> int:
    """The number of cores this process may run on: its CPU affinity (which a
    container's cpuset or `taskset` narrows), or fewer where its cgroup's CPU
    quota allows less (`docker run --cpus`, a Kubernetes limit); at least 1."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    quota = cgroup_cpu_limit()
    return max(1, min(cores, quota) if quota else cores)


def cgroup_cpu_limit(path: Path = Path("/sys/fs/cgroup/cpu.max")) -> int | None:
    """Whole CPUs the cgroup v2 quota allows (`QUOTA PERIOD` in cpu.max, floored,
    at least 1), or None without a quota. The standard library has no reader."""
    try:
        quota, period = path.read_text().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == "max":
        return None
    try:
        return max(1, int(quota) // max(int(period), 1))
    except ValueError:
        return None


def job_threads(concurrency: int = 1, threads: int = 0) -> int:
    """Threads for one of `concurrency` jobs sharing this process's cores:
    `threads` when it is positive (an explicit choice), otherwise
    available_cores() // concurrency, at least 1."""
    if concurrency < 1:
        raise ValueError(f"concurrency must be at least 1, got {concurrency}")
    if threads < 0:
        raise ValueError(f"threads must be 0 (automatic) or positive, got {threads}")
    return threads if threads > 0 else max(1, available_cores() // concurrency)


def use_threads(threads: int) -> None:
    """Make torch (and so the nearest-point pool) use `threads` threads in
    this process from now on."""
    if threads < 1:
        raise ValueError(f"threads must be positive, got {threads}")
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
