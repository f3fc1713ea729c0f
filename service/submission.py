"""Creating a job: its id, the owner's quotas and rate limit, the row, the files,
the first message (what happens to it next: service.lifecycle).

The database row is the record of truth; the store holds the files; the queue
carries only job ids. A job is created only after its input was validated, so
a rejected upload leaves no row and no file. Creating one first claims its id
with the row's insert (the database's primary key decides between two
submissions of one client id), then writes its files and enqueues it: a request
only ever removes a row and files it created itself.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta

import numpy as np
from sqlalchemy import func, select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.db import Database, Frame, Job, JobStatus
from service.queue import JobQueue
from service.status import ACTIVE
from service.store import ArtifactStore
from solver.config import SolverConfig, total_steps


class JobIdTaken(Exception):
    """Another submission created a job with this id first (a concurrent retry)."""


class QuotaExceeded(Exception):
    """The owner has as many unfinished jobs as the limit allows (HTTP 409)."""


class RateLimited(Exception):
    """The owner submitted as many jobs in the last minute as the limit allows (HTTP
    429); retry_after_s: when the oldest of them leaves the window."""

    def __init__(self, message: str, retry_after_s: float) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


RATE_WINDOW_S = 60.0


def _owner_counts_locked(s: Session, owner: str) -> tuple[int, int]:
    """(unfinished, stored) jobs of the owner, counted under a per-owner lock so
    that two submissions cannot both see room for one more: PostgreSQL takes a
    transaction-scoped advisory lock on the owner; SQLite already holds the
    database's write lock once the transaction has inserted its row."""
    if s.get_bind().dialect.name == "postgresql":
        s.execute(text("SELECT pg_advisory_xact_lock(hashtext(:owner))"), {"owner": owner})
    active = s.scalar(select(func.count()).select_from(Job).where(
        Job.owner == owner, Job.status.in_(ACTIVE)))
    stored = s.scalar(select(func.count()).select_from(Job).where(Job.owner == owner))
    return int(active or 0), int(stored or 0)


def check_rate(s: Session, owner: str, max_per_minute: int, *, about_to_add: int = 0) -> None:
    """RateLimited when the owner's jobs created in the last RATE_WINDOW_S seconds,
    plus about_to_add not inserted yet, exceed max_per_minute. The rows decide, so
    every API process counts alike (a job deleted since no longer counts)."""
    since = datetime.now(UTC) - timedelta(seconds=RATE_WINDOW_S)
    recent = list(s.scalars(select(Job.created_at).where(
        Job.owner == owner, Job.created_at > since).order_by(Job.created_at.desc())
        .limit(max_per_minute + 1)))
    if len(recent) + about_to_add <= max_per_minute:
        return
    oldest = recent[-1]  # when it leaves the window, there is room for one more
    oldest = oldest if oldest.tzinfo else oldest.replace(tzinfo=UTC)
    wait = max(1.0, (oldest - since).total_seconds())
    raise RateLimited(f"you submitted {max_per_minute} jobs in the last minute, the limit "
                      f"is {max_per_minute}; retry in {wait:.0f} s", wait)


def new_job_id(requested: str | None) -> str:
    """A job id: the client's (a UUID, normalised) or a fresh uuid4; ValueError otherwise."""
    if requested is None or requested == "":
        return str(uuid.uuid4())
    try:
        return str(uuid.UUID(requested))
    except (ValueError, AttributeError, TypeError) as exc:
        raise ValueError(f"job_id must be a UUID, got {requested!r}") from exc


def create_job(
    db: Database, store: ArtifactStore, queue: JobQueue, *, job_id: str, owner: str,
    frames: list[np.ndarray], config: dict, name: str, source: str,
    ground_truth: dict[str, np.ndarray] | None = None, max_active: int | None = None,
    max_stored: int | None = None, max_per_minute: int | None = None,
) -> Job:
    """Insert the job and its frames, store the input, enqueue it; returns the row.

    frames: T float32 arrays (N_k, 3), already validated. ground_truth: optional
    {"vertices": (T, V, 3), "faces": (F, 3)}. JobIdTaken when a row with job_id
    exists (nothing of it is touched); QuotaExceeded when the owner would have
    more than max_active unfinished or max_stored jobs in all, RateLimited when
    it would have created more than max_per_minute in the last minute (all
    checked atomically with the insert).
    On any other failure nothing is left.
    """
    job = Job(
        id=job_id, owner=owner, name=name, status=JobStatus.queued,
        method=config["method"], preset=config["preset"], config=config, source=source,
        n_frames=len(frames), n_points=int(sum(len(f) for f in frames)),
        has_ground_truth=ground_truth is not None, progress=0.0, stage=JobStatus.queued.value,
        total_iterations=total_steps(SolverConfig.from_dict(config), len(frames)),
        losses={}, queued_at=datetime.now(UTC),
    )
    job.frames = [
        Frame(index=k, n_points=len(f), bbox_min=[float(v) for v in f.min(axis=0)],
              bbox_max=[float(v) for v in f.max(axis=0)])
        for k, f in enumerate(frames)
    ]
    try:
        with db.session() as s:
            s.add(job)
            s.flush()  # the insert first: SQLite's write lock, the id's claim
            if max_active is not None or max_stored is not None or max_per_minute:
                active, stored = _owner_counts_locked(s, owner)
                if max_active is not None and active > max_active:
                    raise QuotaExceeded(f"you have {max_active} unfinished jobs, the limit "
                                        f"is {max_active}")
                if max_stored is not None and stored > max_stored:
                    raise QuotaExceeded(f"you keep {max_stored} jobs, the limit is "
                                        f"{max_stored}; delete some first")
            if max_per_minute is not None:
                check_rate(s, owner, max_per_minute)
    except IntegrityError as exc:
        with db.session() as s:
            if s.get(Job, job_id) is None:  # not a duplicate id: some other constraint
                raise
        raise JobIdTaken(job_id) from exc
    try:
        store.save_frames(job_id, frames)
        if ground_truth is not None:
            store.write_npz(job_id, "input/ground_truth.npz", **ground_truth)
        queue.enqueue(job_id)
    except BaseException:
        with db.session() as s:
            row = s.get(Job, job_id)
            if row is not None:
                s.delete(row)
        store.delete_job(job_id)
        raise
    return job
