"""Parsing uploads in child processes that have a memory limit, a few at a time.

The API process never parses an upload itself. A file that expands beyond what
its size suggests (a PLY whose faces are Python objects in plyfile, a zip near
its expansion limit, a ground truth) hits the child's address-space limit
(RLIMIT_AS, `parse_memory_bytes`) and fails alone: the API answers 413 and
keeps serving. At most `parse_workers` uploads are parsed at once; further
ones wait for a free child. The children are spawned (the API has threads, so
no fork) and kept for the next upload.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

T = TypeVar("T")


class ParseOutOfMemory(Exception):
    """Parsing an upload needed more memory than a parse child may use (HTTP 413)."""


def _limit_memory(limit_bytes: int) -> None:
    """Initializer of a parse child: one BLAS thread, at most limit_bytes of address
    space (numpy is imported after this, under the limit)."""
    import resource

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))


def _call(fn: Callable[..., T], args: tuple, limit_bytes: int) -> T:
    try:
        return fn(*args)
    except MemoryError:
        raise ParseOutOfMemory(
            f"reading this upload needs more than the {limit_bytes:,} bytes of memory a "
            f"parse may use (TCSR_PARSE_MEMORY_BYTES); send fewer or smaller frames") from None


class UploadParser:
    """A pool of `workers` memory-limited child processes that run parse functions."""

    def __init__(self, workers: int, limit_bytes: int) -> None:
        self.workers = workers
        self.limit_bytes = limit_bytes
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    self.workers, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_limit_memory, initargs=(self.limit_bytes,))
            return self._pool

    def run(self, fn: Callable[..., T], *args: Any) -> T:
        """fn(*args) in a parse child (fn and args picklable; fn at a module's top
        level). Its exceptions come back as they were raised; ParseOutOfMemory when
        it ran out of memory or its child died (the pool is then started afresh)."""
        pool = self._executor()
        try:
            return pool.submit(_call, fn, args, self.limit_bytes).result()
        except BrokenProcessPool:
            with self._lock:
                if self._pool is pool:
                    self._pool = None
            pool.shutdown(wait=False, cancel_futures=True)
            raise ParseOutOfMemory(
                f"the process reading this upload died (it may have needed more than the "
                f"{self.limit_bytes:,} bytes of memory a parse may use, "
                f"TCSR_PARSE_MEMORY_BYTES)") from None

    def warm(self) -> None:
        """Start the children now, so that the first upload does not wait for them."""
        pool = self._executor()
        for _ in range(self.workers):
            pool.submit(int)

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
