"""The reconciler: the database is the record of truth, the broker only carries
tickets, and this loop mends where they disagree.

Every `reaper_every_s` it queues again the running jobs whose worker stopped
beating (service.lifecycle.requeue_stale: a crash counted, the job failed after
max_crashes) and sends again the queued jobs the broker lost
(service.lifecycle.requeue_lost; not for the in-process broker, which `tcsr serve`
refills at start). The API process runs one and so does every `tcsr worker`,
so jobs are mended while either is up; two reconcilers at once take each stale
job once (a conditional update on its lease) and a duplicate message is harmless.
"""

from __future__ import annotations

import logging
import threading

from service import lifecycle
from service.db import Database
from service.queue import JobQueue
from service.settings import Settings

log = logging.getLogger("tcsr.reconcile")


def reconcile_once(db: Database, queue: JobQueue, settings: Settings) -> list[str]:
    """One pass; the ids of the jobs queued or sent again."""
    ids = lifecycle.requeue_stale(db, queue, settings.stale_after_s, settings.max_crashes)
    for job_id in ids:
        log.warning("job %s: worker heartbeat stale, requeued", job_id)
    if not queue.in_process and settings.requeue_lost_after_s:
        lost = lifecycle.requeue_lost(db, queue, settings.requeue_lost_after_s)
        for job_id in lost:
            log.warning("job %s: queued but not in the broker, sent again", job_id)
        ids += lost
    return ids


class Reconciler(threading.Thread):
    """reconcile_once every settings.reaper_every_s, until `stop` is set."""

    def __init__(self, db: Database, queue: JobQueue, settings: Settings) -> None:
        super().__init__(name="tcsr-reconciler", daemon=True)
        self.db, self.queue, self.settings = db, queue, settings
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.settings.reaper_every_s):
            try:
                reconcile_once(self.db, self.queue, self.settings)
            except Exception:
                log.exception("reconciler pass failed")
