"""The states of a job, the one list that the database, the lifecycle
(service.lifecycle), the routes, /info, the workers and the Python client read.
Pure Python, so that the client needs no SQLAlchemy."""

from __future__ import annotations

import enum


class JobStatus(enum.StrEnum):
    """Lifecycle states of a job."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    canceled = "canceled"


TERMINAL = frozenset({JobStatus.succeeded, JobStatus.failed, JobStatus.canceled})
"""The states a job ends in (it leaves them only by a restart)."""

ACTIVE = (JobStatus.queued, JobStatus.running)
"""The unfinished states (counted against the owner's quota)."""
