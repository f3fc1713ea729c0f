"""The embedded worker's jobs run in a child process of `tcsr serve`.

The embedded default is one command, but the optimiser must not share the API's
process: its Python work holds the GIL for a share of every step, and on a
small machine its threads take every core, so `GET /jobs/{id}` answers late
while a job runs. `JobProcess` keeps one spawned child (imported once, at a
lower CPU priority, `TCSR_EMBEDDED_NICE`) that runs the jobs the embedded
Celery worker receives, one at a time, exactly as `tcsr worker` would
(worker.tasks.JobRunner: claim with a lease, progress, checkpoints, assets).

The parent's Celery thread sends a job id down a pipe and waits for the
result. If the child dies (killed for memory, crashed), the job it ran counts
a crash at once (service.lifecycle.requeue_crashed: queued again, or failed after
TCSR_MAX_CRASHES) and the next job gets a fresh child; the API keeps serving.
When the service stops, the child is asked to stop (SIGTERM: the job
checkpoints and goes back to the queue) and dies with its parent in any case
(PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

log = logging.getLogger("tcsr.worker")
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Linux: SIGTERM this process when the thread that started it ends."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _serve_jobs(settings: Any, conn: Connection, nice: int) -> None:
    """Child: run the job ids that arrive on `conn`, answer each with its result."""
    _die_with_parent()
    if nice:
        os.nice(nice)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: "
                                                   "%(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    from service.db import Database
    from service.store import ArtifactStore
    from worker.tasks import JobRunner, WorkerContext

    shutdown = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: shutdown.set())
    ctx = WorkerContext(settings, Database(settings.resolved_database_url()),
                        ArtifactStore(settings.data_dir), shutdown)
    conn.send(("ready", os.getpid()))
    while not shutdown.is_set():
        if not conn.poll(0.5):
            continue
        try:
            job_id, worker_name = conn.recv()
        except EOFError:  # the parent went away
            break
        runner = JobRunner(ctx, job_id, worker_name)
        try:
            result = runner.run()
        except Exception as exc:  # JobRunner fails the job itself; this is a bug report
            log.exception("job %s: the job process failed", job_id)
            result = f"error: {type(exc).__name__}"
        log.info("job %s: %s", runner.job_id, result)
        conn.send(("done", result))
    ctx.db.dispose()


class JobProcess:
    """One child process that runs jobs for this process (see the module docstring)."""

    def __init__(self, settings: Any, *, nice: int = 10, stop_timeout_s: float = 60.0) -> None:
        self.settings = settings
        self.nice = nice
        self.stop_timeout_s = stop_timeout_s
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._lock = threading.Lock()  # one job at a time

    def _start(self) -> None:
        context = multiprocessing.get_context("spawn")  # no copy of the API's threads
        parent, child = context.Pipe()
        proc = context.Process(target=_serve_jobs, args=(self.settings, child, self.nice),
                               name="tcsr-job", daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        while not parent.poll(0.5):
            if not proc.is_alive():
                raise RuntimeError(f"the job process exited at start ({proc.exitcode})")
        parent.recv()  # ("ready", pid)

    def run(self, job_id: str, worker_name: str, shutdown: threading.Event) -> tuple[str, int]:
        """Run the job `job_id` in the child; (its result, the child's pid). The result
        is "crashed" when the child died. A set `shutdown` asks the child to stop."""
        with self._lock:
            if self._proc is None or not self._proc.is_alive():
                self._start()
            assert self._proc is not None and self._conn is not None
            proc, conn, pid = self._proc, self._conn, int(self._proc.pid or 0)
            conn.send((job_id, worker_name))
            asked_to_stop = 0.0
            while True:
                try:
                    if conn.poll(0.2):
                        _kind, result = conn.recv()
                        return str(result), pid
                except (EOFError, OSError):
                    pass
                if not proc.is_alive():
                    proc.join()
                    log.error("job %s: the job process (pid %d) died with exit code %s",
                              job_id, pid, proc.exitcode)
                    conn.close()
                    self._proc = self._conn = None
                    return "crashed", pid
                if shutdown.is_set() and not asked_to_stop:
                    os.kill(pid, signal.SIGTERM)
                    asked_to_stop = time.monotonic()
                if asked_to_stop and time.monotonic() - asked_to_stop > self.stop_timeout_s:
                    proc.kill()

    def stop(self, timeout: float = 10.0) -> None:
        """Ask the child to stop (a running job checkpoints) and wait for it."""
        proc = self._proc
        if proc is None:
            return
        if proc.is_alive():
            os.kill(int(proc.pid or 0), signal.SIGTERM)
            proc.join(timeout)
            if proc.is_alive():
                proc.kill()
                proc.join(5)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None
