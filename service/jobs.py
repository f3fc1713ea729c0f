"""Job operations of the API: create, cancel, restart, delete, requeue.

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
from sqlalchemy import and_, case, func, or_, select, text, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.db import TERMINAL, Database, Frame, Job, JobStatus
from service.queue import JobQueue
from service.store import ArtifactStore
from solver.config import SolverConfig, total_steps


class JobConflict(Exception):
    """The operation does not fit the job's state (HTTP 409)."""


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


ACTIVE = (JobStatus.queued, JobStatus.running)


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
        has_ground_truth=ground_truth is not None, progress=0.0, stage="queued",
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


def get_owned(s: Session, job_id: str, owner: str) -> Job | None:
    """The job if it exists and belongs to `owner` (others' jobs look absent)."""
    job = s.get(Job, job_id)
    if job is None or job.owner != owner:
        return None
    return job


def request_cancel(db: Database, job_id: str) -> Job:
    """Flag a job for cancellation; a queued job is canceled at once."""
    with db.session() as s:
        job = s.get(Job, job_id, with_for_update=True)
        if job.status in TERMINAL:
            raise JobConflict(f"job is already {job.status.value}; nothing to cancel")
        job.cancel_requested = True
        if job.status == JobStatus.queued:
            job.status = JobStatus.canceled
            job.stage = "canceled"
            job.finished_at = datetime.now(UTC)
        return job


def restart(db: Database, store: ArtifactStore, queue: JobQueue, job_id: str) -> Job:
    """Queue a finished job again.

    A failed or canceled job resumes from its last checkpoint (its progress is
    kept); a succeeded job is recomputed from scratch (progress back to 0).
    """
    with db.session() as s:
        job = s.get(Job, job_id, with_for_update=True)
        if job.status not in TERMINAL:
            raise JobConflict(f"job is {job.status.value}; only a finished job can be restarted")
        if job.status == JobStatus.succeeded:
            store.remove(job_id, "run")
            store.remove(job_id, "assets")
            job.progress = 0.0
            job.iteration = 0
            job.losses = {}
            job.loss_records.clear()
            job.metrics.clear()
            job.maps.clear()
        job.status = JobStatus.queued
        job.stage = "queued"
        job.cancel_requested = False
        job.crashes = 0  # the user asked for another run: it gets every try again
        job.queued_at = datetime.now(UTC)
        job.error = None
        job.finished_at = None
        job.worker = None
    queue.enqueue(job_id)
    return job


def delete(db: Database, store: ArtifactStore, job_id: str) -> None:
    """Remove a job's rows and files; a running job is asked to stop first."""
    with db.session() as s:
        job = s.get(Job, job_id)
        if job is not None:
            s.delete(job)
    store.delete_job(job_id)


def _crashed(job: Job, max_crashes: int) -> bool:
    """Count a run of `job` that ended with its worker gone; True (and the job
    failed, with the reason) once that has happened max_crashes times. Either way
    the lease moves on, so the old run, should it still be alive, writes nothing."""
    job.crashes = (job.crashes or 0) + 1
    job.worker = None
    job.lease = (job.lease or 0) + 1
    if job.crashes < max_crashes:
        job.status, job.stage, job.queued_at = JobStatus.queued, "requeued", datetime.now(UTC)
        return False
    job.status, job.stage, job.finished_at = JobStatus.failed, "failed", datetime.now(UTC)
    job.eta_s = None
    job.error = (f"its worker stopped while running it {job.crashes} times (killed, for "
                 f"example for lack of memory, or crashed), so it is not run again; a "
                 f"smaller sequence or smaller parameters may fit")
    return True


def requeue_unfinished(db: Database, queue: JobQueue, max_crashes: int) -> list[str]:
    """Queue every queued or running job again (embedded start: the in-memory broker
    lost its messages). A job still running then lost its worker with the last
    process: that counts as a crash (see _crashed). Returns the ids queued."""
    with db.session() as s:
        jobs = list(s.scalars(select(Job).where(
            Job.status.in_([JobStatus.queued, JobStatus.running])).with_for_update()))
        ids = []
        for job in jobs:
            if job.status == JobStatus.running and _crashed(job, max_crashes):
                continue
            job.status, job.worker, job.stage = JobStatus.queued, None, "queued"
            job.queued_at = datetime.now(UTC)
            ids.append(job.id)
    for job_id in ids:
        queue.enqueue(job_id)
    return ids


def requeue_stale(db: Database, queue: JobQueue, stale_after_s: float,
                  max_crashes: int) -> list[str]:
    """Queue again the running jobs whose worker stopped beating (it died), or
    fail those whose workers died max_crashes times (poison jobs).

    The worker that picks one up resumes from the last checkpoint.
    """
    cutoff = datetime.now(UTC) - timedelta(seconds=stale_after_s)
    stale = (Job.status == JobStatus.running, Job.heartbeat_at < cutoff)
    with db.session() as s:
        seen = list(s.execute(select(Job.id, Job.lease).where(*stale)).all())
    ids = []
    for job_id, lease in seen:  # each taken by one reconciler: the lease moves on
        with db.session() as s:
            taken = s.execute(update(Job).where(Job.id == job_id, Job.lease == lease, *stale)
                              .values(lease=Job.lease + 1)
                              .execution_options(synchronize_session=False))
            if taken.rowcount == 1 and not _crashed(s.get(Job, job_id), max_crashes):
                ids.append(job_id)
    for job_id in ids:
        queue.enqueue(job_id)
    return ids


def requeue_crashed(db: Database, queue: JobQueue, worker_prefix: str,
                    max_crashes: int) -> list[str]:
    """The running jobs of a worker process known to be dead (its name in jobs.worker
    starts with `worker_prefix`, e.g. "embedded@host:PID:"): counted as a crash at
    once (see _crashed), queued again or failed. Returns the ids queued."""
    with db.session() as s:
        jobs = list(s.scalars(select(Job).where(
            Job.status == JobStatus.running,
            Job.worker.startswith(worker_prefix, autoescape=True)).with_for_update()))
        ids = [job.id for job in jobs if not _crashed(job, max_crashes)]
    for job_id in ids:
        queue.enqueue(job_id)
    return ids


def requeue_lost(db: Database, queue: JobQueue, after_s: float) -> list[str]:
    """Send again the jobs that have waited as queued for after_s seconds since
    they were last sent, but that the broker does not hold (a message lost to a
    Redis restart, or an enqueue that failed after the commit). Where the broker
    cannot tell what it holds, every such job is sent again: a duplicate
    message is harmless (a worker skips a job that runs or has ended, see
    worker.tasks). Returns the ids sent."""
    cutoff = datetime.now(UTC) - timedelta(seconds=after_s)
    with db.session() as s:
        waiting = list(s.scalars(select(Job).where(
            Job.status == JobStatus.queued,
            func.coalesce(Job.queued_at, Job.created_at) < cutoff).with_for_update()))
        if not waiting:
            return []
        held = queue.pending_ids()
        lost = [job for job in waiting if held is None or job.id not in held]
        for job in lost:
            job.queued_at = datetime.now(UTC)
        ids = [job.id for job in lost]
    for job_id in ids:
        queue.enqueue(job_id)
    return ids


def fair_order(db: Database, hint: str, stale_after_s: float) -> list[str]:
    """The ids of the jobs a worker may claim now, the fairest first.

    Candidates: every queued job, and the job `hint` (the one the message was sent
    for) when it is still marked running but its worker stopped beating. Owners
    take turns: the owner with the fewest running jobs first, then the one served
    longest ago (never served first); one owner's jobs in the order they were
    queued. So one user's hundred queued jobs do not hold back another user's one.
    """
    cutoff = datetime.now(UTC) - timedelta(seconds=stale_after_s)
    with db.session() as s:
        rows = s.execute(select(Job.id, Job.owner, func.coalesce(Job.queued_at, Job.created_at))
                         .where(or_(and_(Job.status == JobStatus.queued,
                                         Job.cancel_requested.is_(False)),
                                    and_(Job.id == hint, Job.status == JobStatus.running,
                                         Job.heartbeat_at < cutoff)))).all()
        owners = {owner for _, owner, _ in rows}
        if not owners:
            return []
        running = dict(s.execute(select(Job.owner, func.count()).where(
            Job.owner.in_(owners), Job.status == JobStatus.running).group_by(Job.owner)).all())
        served = dict(s.execute(select(Job.owner, func.max(Job.started_at)).where(
            Job.owner.in_(owners)).group_by(Job.owner)).all())
    never = datetime.min.replace(tzinfo=UTC)

    def turn(row) -> tuple:
        job_id, owner, queued = row
        last = served.get(owner)
        last = never if last is None else (last if last.tzinfo else last.replace(tzinfo=UTC))
        queued = queued if queued is None or queued.tzinfo else queued.replace(tzinfo=UTC)
        return (running.get(owner, 0), last, queued or never, job_id)

    return [job_id for job_id, _, _ in sorted(rows, key=turn)]


def claim_next(db: Database, hint: str, worker: str, stale_after_s: float,
               tries: int = 8) -> Job | None:
    """Take a lease on the fairest job a worker may run (fair_order), or None.

    The claim is one conditional UPDATE (queued, or running with a stale
    heartbeat; not canceled) that adds one to the job's lease: on SQLite and
    PostgreSQL alike two workers cannot both claim one job, and the returned
    row's `lease` is the fencing token the run must hold for every later write.
    """
    cutoff = datetime.now(UTC) - timedelta(seconds=stale_after_s)
    for job_id in fair_order(db, hint, stale_after_s)[:tries]:
        stamp = datetime.now(UTC)
        with db.session() as s:
            taken = s.execute(update(Job).where(
                Job.id == job_id, Job.cancel_requested.is_(False),
                or_(Job.status == JobStatus.queued,
                    and_(Job.status == JobStatus.running, Job.heartbeat_at < cutoff)),
            ).values(
                status=JobStatus.running, lease=Job.lease + 1, worker=worker,
                attempts=Job.attempts + 1, heartbeat_at=stamp, error=None,
                started_at=func.coalesce(Job.started_at, stamp),
                stage=case((Job.attempts == 0, "starting"), else_="resuming"),
            ).execution_options(synchronize_session=False))
            if taken.rowcount == 1:
                return s.get(Job, job_id)
    return None


def hold_lease(s: Session, job_id: str, lease: int) -> Job | None:
    """In session s: the job, its heartbeat renewed, if its lease is still `lease`;
    None when the job was deleted or its lease moved on (taken over). The
    conditional UPDATE locks the row (PostgreSQL) or the database (SQLite) until s
    commits, so what s does next cannot race a takeover."""
    held = s.execute(update(Job).where(Job.id == job_id, Job.lease == lease)
                     .values(heartbeat_at=datetime.now(UTC))
                     .execution_options(synchronize_session=False))
    if held.rowcount != 1:
        return None
    return s.get(Job, job_id, populate_existing=True)
