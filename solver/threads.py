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

import torch


def available_cores() -> int:
    """The number of cores this process may run on (its CPU affinity, which a
    container's cpuset or `taskset` narrows), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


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
