"""POST /jobs and POST /jobs/from-sample: a new job from an upload or a built-in
sample, checked (parameters, quota, rate, budget) before anything is stored."""

from __future__ import annotations

import json
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, File, Form, HTTPException, UploadFile
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from service import queries, submission
from service.parsing import ParseOutOfMemory
from service.routes.deps import PREFIX, State, User
from service.routes.views import summary
from service.schemas import FromSample, JobSummary
from service.state import ServiceState
from service.uploads import (
    UploadTooLarge,
    limits_from,
    load_frames,
    load_ground_truth,
    save_uploads,
)
from solver.budget import estimate
from solver.config import SolverConfig, effective_iterations, make_config
from solver.contracts import FRAME_FORMATS
from solver.sequence import SequenceError

router = APIRouter()


def _config(state: ServiceState, method: str, preset: str,
            params: dict[str, Any]) -> SolverConfig:
    """Solver configuration (defaults from solver.config); 422 naming the key."""
    params = {k: v for k, v in params.items() if v is not None}
    for forbidden in ("method", "preset"):
        if forbidden in params:
            raise HTTPException(422, f"parameter {forbidden!r}: pass it as its own field")
    try:
        config = make_config(method, preset, params)
    except (ValueError, TypeError) as exc:
        raise HTTPException(422, str(exc)) from exc
    if config.schedule.iterations > state.settings.max_iterations:
        raise HTTPException(422, f"parameter 'iterations' is above this server's limit of "
                                 f"{state.settings.max_iterations}")
    return config


def _check_quota(state: ServiceState, user: str) -> None:
    """The early, unlocked check before an upload is read (create_job checks again,
    atomically with the insert)."""
    with state.db.session() as s:
        active = queries.active_count(s, user)
        if active >= state.settings.max_active_jobs_per_user:
            raise HTTPException(409, f"you have {active} unfinished jobs, the limit is "
                                     f"{state.settings.max_active_jobs_per_user}")
        try:
            submission.check_rate(s, user, state.settings.max_submits_per_minute, about_to_add=1)
        except submission.RateLimited as exc:
            raise _too_many(exc) from exc


def _too_many(exc: submission.RateLimited) -> HTTPException:
    return HTTPException(429, str(exc),
                         headers={"Retry-After": str(max(1, round(exc.retry_after_s)))})


def _existing(state: ServiceState, job_id: str, user: str) -> JobSummary | None:
    """An idempotent retry: the job the client already created under this id."""
    with state.db.session() as s:
        job = queries.job(s, job_id)
        if job is None:
            return None
        if job.owner != user:
            raise HTTPException(409, f"job id {job_id} is taken")
        return summary(job)


def _claim_job_id(
    state: ServiceState, job_id: str | None, user: str
) -> tuple[str, Response | None]:
    """The id for a new job (the client's, if it chose one) and, when that job
    already exists for this user (a retried submit), the 200 answer to give."""
    try:
        jid = submission.new_job_id(job_id)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc
    existing = _existing(state, jid, user)
    return jid, None if existing is None else _already(existing)


def _already(existing: JobSummary) -> Response:
    """The 200 answer to a submission of a job that exists (a retry)."""
    return Response(existing.model_dump_json(), status_code=200, media_type="application/json")


def _check_budget(state: ServiceState, config: SolverConfig, frames: list[np.ndarray]) -> None:
    """422 for a job that cannot fit a worker's memory or the time limit (solver.budget)."""
    budget = estimate(config, len(frames), max(len(f) for f in frames))
    memory = state.settings.job_memory_bytes()
    if budget.peak_bytes > memory:
        part = budget.largest_part()
        raise HTTPException(
            422, f"this job would need about {budget.peak_bytes / 2**30:.1f} GiB of memory "
                 f"(the largest part: {part}, {budget.parts[part] / 2**30:.1f} GiB), above "
                 f"the {memory / 2**30:.1f} GiB a worker of this server has "
                 f"(TCSR_WORKER_MEMORY_BYTES); fewer frames or points, or smaller "
                 f"parameters fit")
    limit, seconds = state.settings.max_job_s, budget.seconds / state.settings.worker_speed
    if limit and seconds > limit:
        raise HTTPException(
            422, f"this job would run for about {_duration(seconds)} on this server's "
                 f"workers, above its time limit of {_duration(limit)} (TCSR_MAX_JOB_S); "
                 f"fewer iterations, frames or smaller parameters fit")


def _duration(seconds: float) -> str:
    """'45 s', '12 min', '3.5 h'."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def _created(state: ServiceState, user: str, job_id: str, frames: list[np.ndarray],
             config: SolverConfig, name: str, source: str, gt: dict | None) -> Response:
    # schedule.iterations_per_frame raises the steps of long sequences: the limit holds there too
    steps = effective_iterations(config, len(frames))
    if steps > state.settings.max_iterations:
        raise HTTPException(
            422, f"parameter 'schedule.iterations_per_frame': {len(frames)} frames x "
                 f"{config.schedule.iterations_per_frame} = {steps} iterations, above this "
                 f"server's limit of {state.settings.max_iterations}; lower it or set "
                 f"'schedule.iterations'")
    _check_budget(state, config, frames)
    for _ in range(2):  # once more if the row that took the id is gone again
        try:
            job = submission.create_job(state.db, state.store, state.queue, job_id=job_id,
                                 owner=user, frames=frames, config=config.to_dict(),
                                 name=name, source=source, ground_truth=gt,
                                 max_active=state.settings.max_active_jobs_per_user,
                                 max_stored=state.settings.max_stored_jobs_per_user,
                                 max_per_minute=state.settings.max_submits_per_minute)
            break
        except submission.QuotaExceeded as exc:
            raise HTTPException(409, str(exc)) from exc
        except submission.RateLimited as exc:
            raise _too_many(exc) from exc
        except submission.JobIdTaken:  # a concurrent retry of this submission won the id
            existing = _existing(state, job_id, user)
            if existing is not None:
                return _already(existing)
    else:
        raise HTTPException(409, f"job id {job_id} is being created and removed; retry")
    body = summary(job).model_dump_json()
    return Response(body, status_code=201, media_type="application/json",
                    headers={"Location": f"{PREFIX}/jobs/{job_id}"})


@router.post("/jobs", status_code=201, response_model=JobSummary, tags=["jobs"],
             summary="Upload a sequence and queue its reconstruction")
async def create_job(
    state: State, user: User,
    files: Annotated[list[UploadFile], File(
        description="the sequence: one .zip or .npz, or one file per frame "
                    f"({' '.join(FRAME_FORMATS)})")],
    ground_truth: Annotated[UploadFile | None, File(
        description="optional NPZ: vertices (T, V, 3) in one vertex order, faces (F, 3)")] = None,
    method: Annotated[str, Form()] = "our",
    preset: Annotated[str, Form()] = "fast",
    name: Annotated[str, Form(max_length=256)] = "",
    job_id: Annotated[str | None, Form(description="client-chosen UUID (safe retries)")] = None,
    iterations: Annotated[int | None, Form()] = None,
    delta: Annotated[int | None, Form()] = None,
    alpha_mc: Annotated[float | None, Form()] = None,
    alpha_rigid: Annotated[float | None, Form()] = None,
    seed: Annotated[int | None, Form()] = None,
    params: Annotated[str, Form(description="JSON object of further solver parameters "
                                            "(GET /parameters)")] = "{}",
) -> Response:
    """Validate the upload and the parameters, store the input, queue the job.

    Answers 201 at once with the job's id, status and links; the optimisation
    runs on a worker. Rejected uploads leave no job and no file.
    """
    jid, known = _claim_job_id(state, job_id, user)
    if known is not None:
        return known
    try:
        extra = json.loads(params or "{}")
    except json.JSONDecodeError as exc:
        raise HTTPException(422, f"params is not valid JSON: {exc}") from exc
    except RecursionError as exc:
        raise HTTPException(422, "params is nested too deeply") from exc
    if not isinstance(extra, dict):
        raise HTTPException(422, "params must be a JSON object of parameter -> value")
    fields = {"iterations": iterations, "delta": delta, "alpha_mc": alpha_mc,
              "alpha_rigid": alpha_rigid, "seed": seed}
    extra.update({k: v for k, v in fields.items() if v is not None})
    config = _config(state, method, preset, extra)
    _check_quota(state, user)
    with state.store.scratch() as tmp:
        try:
            paths = await save_uploads(files, tmp, state.settings.max_upload_bytes)
            loaded = await run_in_threadpool(state.parser.run, load_frames, paths,
                                             state.settings)
            frames = loaded.frames
            gt = None
            if loaded.gt_vertices is not None:
                gt = {"vertices": loaded.gt_vertices}
                if loaded.gt_faces is not None:
                    gt["faces"] = loaded.gt_faces
            if ground_truth is not None and ground_truth.filename:
                gt_dir = tmp / "ground_truth"
                gt_dir.mkdir()
                (gt_path,) = await save_uploads([ground_truth], gt_dir,
                                                state.settings.max_upload_bytes)
                gt = await run_in_threadpool(state.parser.run, load_ground_truth, gt_path,
                                             len(frames), state.settings)
        except (UploadTooLarge, ParseOutOfMemory) as exc:
            raise HTTPException(413, str(exc)) from exc
        except SequenceError as exc:
            raise HTTPException(400, str(exc)) from exc
        source = ", ".join(p.name for p in paths)[:500]
        return await run_in_threadpool(_created, state, user, jid, frames, config,
                                       name or source[:256], source, gt)


@router.post("/jobs/from-sample", status_code=201, response_model=JobSummary, tags=["jobs"],
             summary="Queue the reconstruction of a built-in sample sequence")
def create_from_sample(body: FromSample, state: State, user: User) -> Response:
    """Generate a sample sequence (GET /samples) and queue it like an upload.

    The sample's ground truth comes with it, so the result carries metrics.
    """
    jid, known = _claim_job_id(state, body.job_id, user)
    if known is not None:
        return known
    if body.sample not in state.sample_names():
        raise HTTPException(404, f"no sample {body.sample!r}; choose one of "
                                 f"{', '.join(state.sample_names())}")
    config = _config(state, body.method, body.preset, body.params)
    _check_quota(state, user)
    try:
        frames, gt = state.make_sample(body.sample, body.sample_options)
    except (TypeError, ValueError) as exc:
        raise HTTPException(422, f"sample_options: {exc}") from exc
    from solver.sequence import validate_frames
    try:
        frames = validate_frames(frames, limits_from(state.settings), source=body.sample)
    except SequenceError as exc:
        raise HTTPException(422, str(exc)) from exc
    return _created(state, user, jid, frames, config, body.name or f"sample {body.sample}",
                    f"sample:{body.sample}", gt)
