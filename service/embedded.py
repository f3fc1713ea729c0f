"""One Celery worker running in a thread of the API process (the embedded default).

It is a real Celery WorkController (solo pool, the app's broker, usually
memory://) consuming the same queue that `tcsr worker` consumes at scale. The
task module is loaded by name (`include`), so service/ does not import worker/.
The task runs each job in a child process (worker.child; TCSR_EMBEDDED_JOB_PROCESS),
so the optimiser never holds the API's GIL.
"""

from __future__ import annotations

import threading

from celery import Celery
from celery.utils.nodenames import anon_nodename
from celery.worker import WorkController


class _Controller(WorkController):
    """A WorkController that tells when its consumer is ready."""

    def __init__(self, *args, **kwargs) -> None:
        self.ready = threading.Event()
        super().__init__(*args, **kwargs)

    def on_consumer_ready(self, consumer) -> None:
        self.ready.set()


class EmbeddedWorker:
    """Start/stop one solo-pool Celery worker in a daemon thread."""

    def __init__(self, app: Celery) -> None:
        self.app = app
        self.hostname = f"embedded@{anon_nodename().split('@')[-1]}"
        self.controller: _Controller | None = None
        self.thread: threading.Thread | None = None

    def start(self, timeout: float = 60.0) -> None:
        """Start the worker and wait until it consumes."""
        settings = getattr(self.app, "tcsr_settings", None)
        if settings is not None:  # one job at a time: it owns every core (solver.threads)
            self.app.tcsr_settings = settings.model_copy(update={"worker_concurrency": 1})
            self.app.tcsr_job_process = settings.embedded_job_process  # worker.child
        self.app.loader.import_default_modules()
        self.controller = _Controller(
            app=self.app, hostname=self.hostname, pool="solo", concurrency=1,
            loglevel="WARNING", without_heartbeat=True, without_mingle=True,
            without_gossip=True, queues=[self.app.conf.task_default_queue],
        )
        self.thread = threading.Thread(target=self.controller.start, name="tcsr-worker",
                                       daemon=True)
        self.thread.start()
        if not self.controller.ready.wait(timeout):
            raise RuntimeError("the embedded Celery worker did not start")

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the worker. A running job stops at its next step with a checkpoint and
        stays unfinished in the database: the next start requeues and resumes it."""
        shutdown = getattr(self.app, "tcsr_shutdown", None)
        if shutdown is not None:
            shutdown.set()
        if self.controller is not None:
            self.controller.stop(in_sighandler=False)
        if self.thread is not None:
            self.thread.join(timeout)
        for stop in getattr(self.app, "tcsr_on_stop", []):  # the job process (worker.child)
            stop()
