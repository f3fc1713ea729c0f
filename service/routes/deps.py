"""What every route of /api/v1 shares: the prefix, the documented error answers,
the service's state and the request's user (FastAPI dependencies), and the 404s
for a job that is not the user's or has no results yet."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.orm import Session

from service import queries
from service.auth import Authenticator
from service.db import Job, JobStatus
from service.schemas import ErrorBody
from service.state import ServiceState, get_state

PREFIX = "/api/v1"
ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody} for code in (400, 401, 403, 404, 409, 413, 422, 429, 503, 507)
}

State = Annotated[ServiceState, Depends(get_state)]


async def current_user(request: Request) -> str:
    """The authenticated user of the request (401 when auth is on and no token fits).
    Answered on the event loop unless the token must be looked up in the database."""
    auth: Authenticator = request.app.state.tcsr.auth
    known = auth.known_user(request)
    if known is not None:
        return known
    return await run_in_threadpool(auth, request)


User = Annotated[str, Depends(current_user)]


def owned(s: Session, job_id: str, user: str) -> Job:
    """The user's job `job_id`; 404 when there is none (or it is another user's)."""
    job = queries.owned_job(s, job_id, user)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return job


def succeeded(state: ServiceState, job_id: str, user: str) -> Job:
    """The user's job, which must have succeeded (404 otherwise: no results yet)."""
    with state.db.session() as s:
        job = owned(s, job_id, user)
    if job.status != JobStatus.succeeded:
        raise HTTPException(404, f"job is {job.status.value}: assets are written when it "
                                 "succeeds")
    return job
