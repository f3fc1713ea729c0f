"""The lifecycle of a job: every change of a job row's state, in one module.

    queued --claim_next--> running --Lease.finish--> succeeded
      ^                      |  |---Lease.fail----> failed
      |                      |  '---Lease.cancel--> canceled  (or request_cancel while queued)
      '---requeue_*, Lease.give_back (a dead or stopped worker; failed after max_crashes)
    restart: a finished job back to queued.

The row is the record of truth; the broker only carries job ids. A run holds
a lease: claim_next adds one to jobs.lease and hands the run that number, its
fencing token (a Lease). Every write of the run (progress, heartbeat, stage,
the end, the renames of its files) happens in a transaction that first checks
the token (hold_lease), so a run whose job was deleted or taken over writes
nothing more (LostJob). Whoever takes a job away from a run (a reconciler, the
run's own shutdown) moves the lease on. The API (routes, service.reconcile) and
the workers (worker.tasks) change a job's state only through this module.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import and_, case, delete, func, or_, select, update
from sqlalchemy.orm import Session

from service.db import TERMINAL, CorrespondenceMap, Database, Job, JobStatus, LossRecord, Metric
from service.queue import JobQueue
from service.store import ArtifactStore

ERROR_CHARS = 4000  # a failed job's error message is cut to this length


class JobConflict(Exception):
    """The operation does not fit the job's state (HTTP 409)."""


class LostJob(Exception):
    """The job was deleted or taken over by another worker while this one ran it."""


def _now() -> datetime:
    return datetime.now(UTC)


def _end(job: Job, status: JobStatus) -> None:
    """The job ends in `status` (a terminal state); its stage says so too."""
    job.status, job.stage, job.finished_at = status, status.value, _now()


def _queue(job: Job, stage: str) -> None:
    """The job waits in the queue again, from now."""
    job.status, job.stage, job.queued_at = JobStatus.queued, stage, _now()


# --------------------------------------------------------------------------- the API's

def request_cancel(db: Database, job_id: str) -> Job:
    """Flag a job for cancellation; a queued job is canceled at once."""
    with db.session() as s:
        job = s.get(Job, job_id, with_for_update=True)
        if job.status in TERMINAL:
            raise JobConflict(f"job is already {job.status.value}; nothing to cancel")
        job.cancel_requested = True
        if job.status == JobStatus.queued:
            _end(job, JobStatus.canceled)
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
        _queue(job, JobStatus.queued.value)
        job.cancel_requested = False
        job.crashes = 0  # the user asked for another run: it gets every try again
        job.error = None
        job.finished_at = None
        job.worker = None
    queue.enqueue(job_id)
    return job


def delete_job(db: Database, store: ArtifactStore, job_id: str) -> None:
    """Remove a job's rows and files; a running job sees its row gone and stops."""
    with db.session() as s:
        job = s.get(Job, job_id)
        if job is not None:
            s.delete(job)
    store.delete_job(job_id)


# --------------------------------------------------------------------------- requeueing

def _crashed(job: Job, max_crashes: int) -> bool:
    """Count a run of `job` that ended with its worker gone; True (and the job
    failed, with the reason) once that has happened max_crashes times. Either way
    the lease moves on, so the old run, should it still be alive, writes nothing."""
    job.crashes = (job.crashes or 0) + 1
    job.worker = None
    job.lease = (job.lease or 0) + 1
    if job.crashes < max_crashes:
        _queue(job, "requeued")
        return False
    _end(job, JobStatus.failed)
    job.eta_s = None
    job.error = (f"its worker stopped while running it {job.crashes} times (killed, for "
                 f"example for lack of memory, or crashed), so it is not run again; a "
                 f"smaller sequence or smaller parameters may fit")
    return True


def _send(queue: JobQueue, ids: list[str]) -> list[str]:
    """Enqueue each id (after the commit that queued it); returns ids."""
    for job_id in ids:
        queue.enqueue(job_id)
    return ids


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
            _queue(job, JobStatus.queued.value)
            job.worker = None
            ids.append(job.id)
    return _send(queue, ids)


def requeue_stale(db: Database, queue: JobQueue, stale_after_s: float,
                  max_crashes: int) -> list[str]:
    """Queue again the running jobs whose worker stopped beating (it died), or
    fail those whose workers died max_crashes times (poison jobs).

    The worker that picks one up resumes from the last checkpoint.
    """
    cutoff = _now() - timedelta(seconds=stale_after_s)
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
    return _send(queue, ids)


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
    return _send(queue, ids)


def requeue_lost(db: Database, queue: JobQueue, after_s: float) -> list[str]:
    """Send again the jobs that have waited as queued for after_s seconds since
    they were last sent, but that the broker does not hold (a message lost to a
    Redis restart, or an enqueue that failed after the commit). Where the broker
    cannot tell what it holds, every such job is sent again: a duplicate
    message is harmless (a worker skips a job that runs or has ended, see
    claim_next). Returns the ids sent."""
    cutoff = _now() - timedelta(seconds=after_s)
    with db.session() as s:
        waiting = list(s.scalars(select(Job).where(
            Job.status == JobStatus.queued,
            func.coalesce(Job.queued_at, Job.created_at) < cutoff).with_for_update()))
        if not waiting:
            return []
        held = queue.pending_ids()
        lost = [job for job in waiting if held is None or job.id not in held]
        for job in lost:
            job.queued_at = _now()
        ids = [job.id for job in lost]
    return _send(queue, ids)


# --------------------------------------------------------------------------- claiming

def fair_order(db: Database, hint: str, stale_after_s: float) -> list[str]:
    """The ids of the jobs a worker may claim now, the fairest first.

    Candidates: every queued job, and the job `hint` (the one the message was sent
    for) when it is still marked running but its worker stopped beating. Owners
    take turns: the owner with the fewest running jobs first, then the one served
    longest ago (never served first); one owner's jobs in the order they were
    queued. So one user's hundred queued jobs do not hold back another user's one.
    """
    cutoff = _now() - timedelta(seconds=stale_after_s)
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
    cutoff = _now() - timedelta(seconds=stale_after_s)
    for job_id in fair_order(db, hint, stale_after_s)[:tries]:
        stamp = _now()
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


def cancel_abandoned(db: Database, job_id: str, stale_after_s: float) -> None:
    """A job whose worker died after a cancel was asked: canceled, not run again."""
    stale = _now() - timedelta(seconds=stale_after_s)
    with db.session() as s:
        job = s.get(Job, job_id, with_for_update=True)
        if (job is not None and job.cancel_requested and job.status == JobStatus.running
                and job.heartbeat_at is not None and job.heartbeat_at < stale):
            _end(job, JobStatus.canceled)
            job.lease += 1


def hold_lease(s: Session, job_id: str, lease: int) -> Job | None:
    """In session s: the job, its heartbeat renewed, if its lease is still `lease`;
    None when the job was deleted or its lease moved on (taken over). The
    conditional UPDATE locks the row (PostgreSQL) or the database (SQLite) until s
    commits, so what s does next cannot race a takeover."""
    held = s.execute(update(Job).where(Job.id == job_id, Job.lease == lease)
                     .values(heartbeat_at=_now())
                     .execution_options(synchronize_session=False))
    if held.rowcount != 1:
        return None
    return s.get(Job, job_id, populate_existing=True)


# --------------------------------------------------------------------------- a run's

@dataclass(frozen=True)
class Lease:
    """A run's hold on job `job_id`: the fencing token `token` that claim_next gave
    it. Every method writes only while the row still holds the token (else LostJob);
    ran_s arguments are the seconds the run has taken so far (elapsed_s is at least
    that at its end)."""

    db: Database
    job_id: str
    token: int

    @contextmanager
    def held(self) -> Iterator[tuple[Session, Job]]:
        """A transaction in which the job is still this run's (LostJob if not)."""
        with self.db.session() as s:
            job = hold_lease(s, self.job_id, self.token)
            if job is None:
                raise LostJob(self.job_id)
            yield s, job

    @contextmanager
    def fenced(self) -> Iterator[None]:
        """The write guard of the run's files (solver.files): the rename happens in
        the transaction that checked the lease, or not at all (LostJob)."""
        with self.held():
            yield

    def beat(self) -> None:
        """The run's heartbeat."""
        with self.held() as (_, job):
            job.heartbeat_at = _now()

    def set_stage(self, stage: str) -> None:
        with self.held() as (_, job):
            job.stage = stage
            job.heartbeat_at = _now()

    def progress(self, p: Any | None, history: list[dict[str, Any]]) -> None:
        """Write the solver's latest progress report p (solver.run.Progress, or None)
        and the loss history since the last write ({iteration, elapsed_s, losses})."""
        with self.held() as (s, job):
            if p is not None:
                pct = 99.0 * min(max(float(p.fraction), 0.0), 1.0)
                job.progress = max(job.progress, round(pct, 3))  # never goes down
                job.stage = str(p.stage)
                job.iteration = int(p.iteration)
                job.total_iterations = int(p.total)
                if p.losses:
                    job.losses = {k: float(v) for k, v in p.losses.items()}
                job.elapsed_s = float(p.elapsed_s)
                job.eta_s = None if p.eta_s is None else float(p.eta_s)
            job.heartbeat_at = _now()
            if history:
                # after a resume the solver repeats iterations past the checkpoint:
                # replace those rows rather than duplicating them
                first = min(h["iteration"] for h in history)
                s.execute(delete(LossRecord).where(LossRecord.job_id == self.job_id,
                                                   LossRecord.iteration >= first))
                s.flush()
                by_iter = {h["iteration"]: h for h in history}
                s.add_all(LossRecord(job_id=self.job_id, **h) for h in by_iter.values())

    def stop_asked(self) -> str | None:
        """"lost" (deleted, or taken over), "canceled" (the user asked) or None; reads
        the row only."""
        with self.db.session() as s:
            job = s.get(Job, self.job_id)
            if job is None or job.lease != self.token:
                return "lost"
            return JobStatus.canceled.value if job.cancel_requested else None

    def deleted(self) -> bool:
        """True when the job's row is gone."""
        with self.db.session() as s:
            return s.get(Job, self.job_id) is None

    def finish(self, *, maps: list[CorrespondenceMap], metrics: dict[str, float],
               device: str | None, quality: dict | None, wall_s: float | None,
               ran_s: float) -> None:
        """Succeeded: the correspondence maps (rows of frame k), the metrics and the
        final state, in one transaction."""
        with self.held() as (s, job):
            s.execute(delete(CorrespondenceMap).where(CorrespondenceMap.job_id == self.job_id))
            s.execute(delete(Metric).where(Metric.job_id == self.job_id))
            s.flush()
            s.add_all(maps)
            s.add_all(Metric(job_id=self.job_id, name=n, value=v) for n, v in metrics.items())
            job.status, job.stage, job.progress = JobStatus.succeeded, "done", 100.0
            job.finished_at = _now()
            job.eta_s = 0.0
            job.device = device
            job.quality = quality
            if wall_s is not None:
                job.elapsed_s = max(job.elapsed_s, float(wall_s))
            _record_elapsed(job, ran_s)

    def fail(self, message: str, ran_s: float) -> None:
        """Failed, with the reason (cut to ERROR_CHARS)."""
        with self.held() as (_, job):
            _end(job, JobStatus.failed)
            job.error = message[:ERROR_CHARS]
            job.eta_s = None
            _record_elapsed(job, ran_s)

    def cancel(self, ran_s: float) -> None:
        """Canceled: the run stopped at the user's request."""
        with self.held() as (_, job):
            _end(job, JobStatus.canceled)
            job.eta_s = None
            _record_elapsed(job, ran_s)

    def give_back(self, ran_s: float) -> None:
        """Back in the queue (the worker shuts down): the lease moves on, so this run
        writes nothing more, and the next worker resumes from the checkpoint."""
        with self.held() as (_, job):
            _queue(job, "interrupted")
            job.worker = None
            job.lease += 1
            _record_elapsed(job, ran_s)


def _record_elapsed(job: Job, ran_s: float) -> None:
    """At the end of an attempt: elapsed_s is at least how long it ran (the solver's
    last progress report can be far older, e.g. a cancel before its first log)."""
    job.elapsed_s = max(float(job.elapsed_s or 0.0), ran_s)
