"""The reads the API's routes make, each in a session the route opens. A job of
another owner reads as absent."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime

from sqlalchemy import func, select, text
from sqlalchemy.orm import Session, selectinload

from service.db import Job, JobStatus
from service.status import ACTIVE


def job(s: Session, job_id: str) -> Job | None:
    """The job `job_id`, whoever owns it."""
    return s.get(Job, job_id)


def owned_job(s: Session, job_id: str, owner: str) -> Job | None:
    """The job if it exists and belongs to `owner` (others' jobs look absent)."""
    found = s.get(Job, job_id)
    if found is None or found.owner != owner:
        return None
    return found


def active_count(s: Session, owner: str) -> int:
    """The owner's unfinished (queued or running) jobs."""
    return int(s.scalar(select(func.count()).select_from(Job).where(
        Job.owner == owner, Job.status.in_(list(ACTIVE)))) or 0)


def queued_count(s: Session) -> int:
    """Every owner's queued jobs."""
    return int(s.scalar(select(func.count()).select_from(Job)
                        .where(Job.status == JobStatus.queued)) or 0)


def job_page(s: Session, owner: str, status: JobStatus | None, limit: int,
             offset: int) -> tuple[int, Sequence[Job]]:
    """(how many jobs the owner has in `status` (any when None), the page of them
    from `offset`, newest first)."""
    where = [Job.owner == owner]
    if status is not None:
        where.append(Job.status == status)
    total = s.scalar(select(func.count()).select_from(Job).where(*where))
    rows = s.scalars(select(Job).where(*where).order_by(Job.created_at.desc(), Job.id)
                     .limit(limit).offset(offset)).all()
    return int(total or 0), rows


def job_version(s: Session, job_id: str, owner: str) -> datetime | None:
    """When the owner's job last changed (every change moves jobs.updated_at), or
    None when there is no such job."""
    return s.scalar(select(Job.updated_at).where(Job.id == job_id, Job.owner == owner))


def job_detail(s: Session, job_id: str, *, frames: bool) -> Job | None:
    """The job with its loss history and metrics (and its frames) loaded."""
    loads = [selectinload(Job.loss_records), selectinload(Job.metrics)]
    if frames:
        loads.append(selectinload(Job.frames))
    return s.scalar(select(Job).where(Job.id == job_id).options(*loads))


def ping(s: Session) -> None:
    """A round trip to the database (raises when it does not answer)."""
    s.execute(text("SELECT 1"))
