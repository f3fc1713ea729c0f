"""One Celery worker running in a thread of the API process (the embedded default).

It is a real Celery WorkController (solo pool, the settings' broker, usually
memory://, which every app of the process shares) consuming the same queue that
`tcsr worker` consumes at scale, on a worker app of its own
(worker.app.create_worker_app). The task runs each job in a child process
(worker.child; TCSR_EMBEDDED_JOB_PROCESS), so the optimiser never holds the
API's GIL. `tcsr serve` hands EmbeddedWorker to service.app.create_app as its
embedded_worker_factory: service/ does not import worker/.
"""

from __future__ import annotations

import threading

from celery.utils.nodenames import anon_nodename
from celery.worker import WorkController

from service.settings import Settings
from worker.app import create_worker_app


class _Controller(WorkController):
    """A WorkController that tells when its consumer is ready."""

    def __init__(self, *args, **kwargs) -> None:
        self.ready = threading.Event()
        super().__init__(*args, **kwargs)

    def on_consumer_ready(self, consumer) -> None:
        self.ready.set()


class EmbeddedWorker:
    """Start/stop one solo-pool Celery worker in a daemon thread."""

    def __init__(self, settings: Settings) -> None:
        # one job at a time: it owns every core (solver.threads)
        self.worker = create_worker_app(settings.model_copy(update={"worker_concurrency": 1}),
                                        job_process=settings.embedded_job_process)
        self.hostname = f"embedded@{anon_nodename().split('@')[-1]}"
        self.controller: _Controller | None = None
        self.thread: threading.Thread | None = None

    def start(self, timeout: float = 60.0) -> None:
        """Start the worker and wait until it consumes."""
        app = self.worker.app
        self.controller = _Controller(
            app=app, hostname=self.hostname, pool="solo", concurrency=1,
            loglevel="WARNING", without_heartbeat=True, without_mingle=True,
            without_gossip=True, queues=[app.conf.task_default_queue],
        )
        self.thread = threading.Thread(target=self._consume, name="tcsr-worker", daemon=True)
        self.thread.start()
        if not self.controller.ready.wait(timeout):
            raise RuntimeError("the embedded Celery worker did not start")

    def _consume(self) -> None:
        """The worker thread: the solo pool runs each task here, and Celery finds the
        task's app as this thread's current app."""
        self.worker.app.set_current()
        assert self.controller is not None
        self.controller.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the worker. A running job stops at its next step with a checkpoint and
        stays unfinished in the database: the next start requeues and resumes it."""
        self.worker.jobs.stop_running()
        if self.controller is not None:
            self.controller.stop(in_sighandler=False)
        if self.thread is not None:
            self.thread.join(timeout)
        self.worker.jobs.close()  # the job process (worker.child)
