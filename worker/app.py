"""The workers' Celery app: the service's app (service.queue.make_celery) with
the task `tcsr.run_job` registered on it, and what that task runs jobs with.

`tcsr worker` (worker.node) and the in-process worker of `tcsr serve`
(worker.embedded) each build one with create_worker_app;
`celery -A worker.app worker` builds one from the environment's settings.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

from celery import Celery
from celery.signals import worker_shutting_down

from service.db import Database
from service.lifecycle import requeue_crashed
from service.queue import RUN_JOB, JobQueue, make_celery
from service.settings import Settings, get_settings
from service.store import ArtifactStore
from worker.child import JobProcess
from worker.tasks import JobRunner, WorkerContext

log = logging.getLogger("tcsr.worker")


class JobWorker:
    """What the task runs a worker's jobs with: its context (database and store,
    made when the first job comes, in the process that runs it: each prefork child
    makes its own), its shutdown flag and, where `job_process` is set (the embedded
    worker), the child process the jobs run in (worker.child)."""

    def __init__(self, settings: Settings, *, job_process: bool = False) -> None:
        self.settings = settings
        self.job_process = job_process
        self.shutdown = threading.Event()
        self._ctx: WorkerContext | None = None
        self._process: JobProcess | None = None
        self._lock = threading.Lock()

    def context(self) -> WorkerContext:
        """The WorkerContext (the database migrated on first use)."""
        with self._lock:
            if self._ctx is None:
                db = Database(self.settings.resolved_database_url())
                db.migrate()
                self._ctx = WorkerContext(self.settings, db,
                                          ArtifactStore(self.settings.data_dir), self.shutdown)
            return self._ctx

    def run(self, job_id: str, hostname: str | None, queue: JobQueue) -> str:
        """Run the job of one message (JobRunner, or the job process); its result."""
        ctx = self.context()
        if self.job_process:
            return self._run_in_child(ctx, job_id, hostname or "embedded", queue)
        runner = JobRunner(ctx, job_id, hostname or "worker",
                           lambda: queue.enqueue(runner.job_id))
        result = runner.run()
        log.info("job %s: %s", runner.job_id, result)
        return result

    def _run_in_child(self, ctx: WorkerContext, job_id: str, worker_name: str,
                      queue: JobQueue) -> str:
        """The embedded worker's run of a job: in its child process (worker.child). A
        child that died takes its job's crash with it at once (requeued or failed)."""
        if self._process is None:
            self._process = JobProcess(ctx.settings, nice=ctx.settings.embedded_nice)
        result, pid = self._process.run(job_id, worker_name, ctx.shutdown)
        if result == "crashed":
            for requeued in requeue_crashed(ctx.db, queue, f"{worker_name}:{pid}:",
                                            ctx.settings.max_crashes):
                log.warning("job %s: its job process died; queued again", requeued)
        return result

    def stop_running(self, **_: Any) -> None:
        """Warm shutdown (SIGTERM, or the embedded worker's stop): running jobs
        checkpoint, go back to the queue, and stop."""
        self.shutdown.set()

    def close(self) -> None:
        """Once the worker has stopped consuming: stop the job process, if any."""
        if self._process is not None:
            self._process.stop()


@dataclass(frozen=True)
class WorkerApp:
    """A worker's Celery app (RUN_JOB registered), the queue it requeues on, and
    the JobWorker its task runs."""

    app: Celery
    queue: JobQueue
    jobs: JobWorker


def create_worker_app(settings: Settings, *, job_process: bool = False) -> WorkerApp:
    """The Celery app of a worker for `settings`, with RUN_JOB registered on it
    alone (not shared with other apps); a warm shutdown of a `celery worker` running
    it stops its jobs (JobWorker.stop_running)."""
    app = make_celery(settings)
    queue = JobQueue(settings, app)
    jobs = JobWorker(settings, job_process=job_process)

    @app.task(name=RUN_JOB, bind=True, shared=False, acks_late=True,
              reject_on_worker_lost=True, ignore_result=True)
    def run_job(task: Any, job_id: str) -> str:
        """Run job `job_id` (the message carries only the id; the row has the rest)."""
        return jobs.run(job_id, task.request.hostname, queue)

    worker_shutting_down.connect(jobs.stop_running)  # held weakly: it lives with app
    return WorkerApp(app, queue, jobs)


def __getattr__(name: str) -> Celery:
    """`celery -A worker.app worker`: the module's `app`, built from the
    environment's settings when it is asked for."""
    if name == "app":
        return create_worker_app(get_settings()).app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
