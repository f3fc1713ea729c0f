"""The jobs of a user: list, read, follow (server-sent events), cancel, restart,
delete. The state changes are service.lifecycle's."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response, StreamingResponse

from service import lifecycle, queries
from service.db import TERMINAL, JobStatus
from service.routes.deps import State, User, owned
from service.routes.views import detail, summary
from service.schemas import JobDetail, JobList, JobSummary

router = APIRouter()


@router.get("/jobs", response_model=JobList, tags=["jobs"], summary="List your jobs")
def list_jobs(
    state: State, user: User,
    status: Annotated[JobStatus | None, Query(description="only jobs in this state")] = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> JobList:
    """Newest first."""
    with state.db.session() as s:
        total, rows = queries.job_page(s, user, status, limit, offset)
        return JobList(items=[summary(j) for j in rows], total=total, limit=limit,
                       offset=offset)


@router.get("/jobs/{job_id}", response_model=JobDetail, tags=["jobs"],
            summary="A job's status, progress, losses, timings and metrics")
def get_job(
    job_id: str, state: State, user: User,
    frames: Annotated[bool, Query(description="include the per-frame point counts and "
                                              "bounding boxes")] = False,
) -> Response:
    with state.db.session() as s:
        # every change of a job (progress, losses, heartbeat, metrics, the end) moves
        # its updated_at: a poll of an unchanged job is answered from the cache
        version = queries.job_version(s, job_id, user)
        if version is None:
            raise HTTPException(404, f"no job {job_id!r}")
        key = (job_id, frames, version)
        body = state.job_bodies.get(key)
        if body is None:
            job = queries.job_detail(s, job_id, frames=frames)
            if job is None:
                raise HTTPException(404, f"no job {job_id!r}")
            # serialised here once (a returned model would be validated a second time)
            body = detail(job, state, with_frames=frames).model_dump_json().encode()
            state.job_bodies.put(key, body)
        return Response(body, media_type="application/json")


@router.get("/jobs/{job_id}/events", tags=["jobs"], response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "`progress` events (a JobSummary as JSON), "
                                            "then one `end` event"}})
async def job_events(job_id: str, request: Request, state: State, user: User) -> Response:
    """Server-sent events: a `progress` event whenever the job changes, `end` when it is done."""

    def snapshot() -> JobSummary | None:
        with state.db.session() as s:
            job = queries.owned_job(s, job_id, user)
            return None if job is None else summary(job)

    first = await run_in_threadpool(snapshot)
    if first is None:
        raise HTTPException(404, f"no job {job_id!r}")

    async def stream():
        last = None
        quiet = 0.0
        current: JobSummary | None = first
        while True:
            if current is None:
                yield "event: end\ndata: {\"status\": \"deleted\"}\n\n"
                return
            payload = current.model_dump_json()
            if payload != last:
                yield f"event: progress\ndata: {payload}\n\n"
                last, quiet = payload, 0.0
            if current.status in TERMINAL:
                yield f"event: end\ndata: {payload}\n\n"
                return
            if quiet > 15:
                yield ": keep-alive\n\n"
                quiet = 0.0
            if await request.is_disconnected():
                return
            await asyncio.sleep(state.settings.events_poll_s)
            quiet += state.settings.events_poll_s
            current = await run_in_threadpool(snapshot)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.post("/jobs/{job_id}/cancel", response_model=JobSummary, tags=["jobs"],
             summary="Stop a job (the worker stops within seconds)")
def cancel_job(job_id: str, state: State, user: User) -> JobSummary:
    with state.db.session() as s:
        owned(s, job_id, user)
    try:
        job = lifecycle.request_cancel(state.db, job_id)
    except lifecycle.JobConflict as exc:
        raise HTTPException(409, str(exc)) from exc
    return summary(job)


@router.post("/jobs/{job_id}/restart", response_model=JobSummary, tags=["jobs"],
             summary="Queue a finished job again")
def restart_job(job_id: str, state: State, user: User) -> JobSummary:
    """Failed or canceled: resumes from its checkpoint. Succeeded: recomputed."""
    with state.db.session() as s:
        owned(s, job_id, user)
    state.forget(job_id)
    try:
        job = lifecycle.restart(state.db, state.store, state.queue, job_id)
    except lifecycle.JobConflict as exc:
        raise HTTPException(409, str(exc)) from exc
    with state.db.session() as s:
        return summary(queries.job(s, job.id))


@router.delete("/jobs/{job_id}", status_code=204, tags=["jobs"],
               summary="Remove a job, its rows and its files")
def delete_job(job_id: str, state: State, user: User) -> Response:
    """A running job is stopped (its worker sees the row gone) and removed."""
    with state.db.session() as s:
        owned(s, job_id, user)
    lifecycle.delete_job(state.db, state.store, job_id)
    state.forget(job_id)
    return Response(status_code=204)
