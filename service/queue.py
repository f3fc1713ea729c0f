"""The broker side of the service: a Celery app that sends, and the job queue.

The API enqueues a job by task *name* (`send_task`), so service/ never imports
worker/; the workers register that task on an app of their own built on the
same configuration (worker.app.create_worker_app). The message carries only
the job id; the job row is the record of truth.
"""

from __future__ import annotations

import re

from celery import Celery

from service.settings import Settings

RUN_JOB = "tcsr.run_job"
_UUID = re.compile(rb"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def make_celery(settings: Settings) -> Celery:
    """A Celery app for the broker in `settings` (memory:// = in-process), with no
    task of its own: it sends RUN_JOB by name."""
    app = Celery("tcsr", broker=settings.broker_url)
    app.conf.update(
        task_default_queue=settings.queue,
        task_acks_late=True,  # a worker that dies mid-job leaves the message unacked
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_ignore_result=True,
        task_serializer="json",
        accept_content=["json"],
        broker_connection_retry_on_startup=True,
        broker_transport_options={"visibility_timeout": settings.visibility_timeout_s},
        worker_hijack_root_logger=False,
        worker_cancel_long_running_tasks_on_connection_loss=False,
    )
    return app


class JobQueue:
    """Sends job ids to the workers; counts what waits in the broker."""

    def __init__(self, settings: Settings, app: Celery | None = None) -> None:
        self.settings = settings
        self.app = app or make_celery(settings)

    @property
    def in_process(self) -> bool:
        """True when the broker is Celery's in-memory transport (embedded default)."""
        return self.settings.broker_url.startswith("memory")

    def enqueue(self, job_id: str) -> None:
        """Queue `tcsr.run_job(job_id)`."""
        self.app.send_task(RUN_JOB, args=[job_id], queue=self.settings.queue)

    def pending_ids(self) -> set[str] | None:
        """Job ids the broker holds: waiting in the queue or taken by a worker and not
        yet acknowledged. Redis only (kombu keeps them in the queue's list and in
        the `unacked` hash); None where the broker cannot be asked. The ids are
        found in the raw messages (their headers name the task's arguments)."""
        if not self.settings.broker_url.startswith(("redis://", "rediss://")):
            return None
        import redis

        try:
            client = redis.Redis.from_url(self.settings.broker_url)
            raw = [*client.lrange(self.settings.queue, 0, -1), *client.hvals("unacked")]
        except redis.RedisError:
            return None
        return {m.decode() for blob in raw for m in _UUID.findall(blob)}

    def length(self) -> int | None:
        """Messages waiting in the broker's queue (None when it cannot be asked)."""
        try:
            with self.app.connection_for_write() as conn:
                _, count, _ = conn.default_channel.queue_declare(
                    queue=self.settings.queue, passive=True)
                return int(count)
        except Exception:
            return None

    def workers(self, timeout: float = 0.5) -> list[str]:
        """Names of the workers that answer a ping (empty when none answers)."""
        if self.in_process:
            return []
        try:
            replies = self.app.control.ping(timeout=timeout) or []
        except Exception:
            return []
        return sorted(name for reply in replies for name in reply)
