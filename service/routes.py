"""The /api/v1 routes: jobs, their events, assets and correspondences; info."""

from __future__ import annotations

import asyncio
import io
import json
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, File, Form, HTTPException, Query, Request, UploadFile
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, Response, StreamingResponse
from sqlalchemy import func, select, text
from sqlalchemy.orm import selectinload

import solver
from service import jobs as ops
from service.auth import Authenticator
from service.db import TERMINAL, Job, JobStatus
from service.parsing import ParseOutOfMemory
from service.schemas import (
    AssetInfo,
    Correspondences,
    ErrorBody,
    FrameInfo,
    FromSample,
    Health,
    Info,
    JobDetail,
    JobList,
    JobSummary,
    LossPoint,
    SampleInfo,
    Timings,
)
from service.state import ServiceState, get_state
from service.uploads import (
    UploadTooLarge,
    limits_from,
    load_frames,
    load_ground_truth,
    save_uploads,
)
from solver.budget import estimate
from solver.config import SolverConfig, effective_iterations, has_surface, make_config
from solver.contracts import ASSETS, FRAME_FORMATS, SEQUENCE_FORMATS, asset_pattern
from solver.sequence import SequenceError

PREFIX = "/api/v1"
ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody} for code in (400, 401, 403, 404, 409, 413, 422, 429, 503, 507)
}
router = APIRouter(prefix=PREFIX, responses=ERRORS)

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
ASSET_RE = asset_pattern()


# --------------------------------------------------------------------------- views

def _links(job_id: str) -> dict[str, str]:
    base = f"{PREFIX}/jobs/{job_id}"
    return {"self": base, "events": f"{base}/events", "cancel": f"{base}/cancel",
            "restart": f"{base}/restart", "assets": f"{base}/assets",
            "animation": f"{base}/assets/animation.glb",
            "correspondences": f"{base}/correspondences"}


def summary(job: Job) -> JobSummary:
    """The list view of a job."""
    return JobSummary(
        id=job.id, name=job.name, status=job.status, method=job.method, preset=job.preset,
        n_frames=job.n_frames, n_points=job.n_points, progress=round(job.progress, 3),
        stage=job.stage, iteration=job.iteration, total_iterations=job.total_iterations,
        losses=job.losses or {}, error=job.error, cancel_requested=job.cancel_requested,
        attempts=job.attempts, has_ground_truth=job.has_ground_truth,
        quality=job.quality,
        timings=Timings(created_at=job.created_at, started_at=job.started_at,
                        finished_at=job.finished_at, heartbeat_at=job.heartbeat_at,
                        elapsed_s=job.elapsed_s, eta_s=job.eta_s),
        links=_links(job.id),
    )


def detail(job: Job, state: ServiceState, with_frames: bool = True) -> JobDetail:
    """The full view of a job (loads its history, metrics and frames)."""
    base = summary(job).model_dump()
    return JobDetail(
        **base, config=job.config, source=job.source, worker=job.worker, device=job.device,
        loss_history=[LossPoint(iteration=r.iteration, elapsed_s=r.elapsed_s, losses=r.losses)
                      for r in job.loss_records],
        metrics={m.name: m.value for m in job.metrics},
        frames=[FrameInfo(index=f.index, n_points=f.n_points, bbox_min=f.bbox_min,
                          bbox_max=f.bbox_max) for f in job.frames] if with_frames else None,
        assets=state.list_assets(job.id) if job.status == JobStatus.succeeded else [],
    )


def _owned(state: ServiceState, s, job_id: str, user: str) -> Job:
    job = ops.get_owned(s, job_id, user)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return job


# --------------------------------------------------------------------------- creating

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
        active = s.scalar(select(func.count()).select_from(Job).where(
            Job.owner == user, Job.status.in_([JobStatus.queued, JobStatus.running])))
        if active >= state.settings.max_active_jobs_per_user:
            raise HTTPException(409, f"you have {active} unfinished jobs, the limit is "
                                     f"{state.settings.max_active_jobs_per_user}")
        try:
            ops.check_rate(s, user, state.settings.max_submits_per_minute, about_to_add=1)
        except ops.RateLimited as exc:
            raise _too_many(exc) from exc


def _too_many(exc: ops.RateLimited) -> HTTPException:
    return HTTPException(429, str(exc),
                         headers={"Retry-After": str(max(1, round(exc.retry_after_s)))})


def _existing(state: ServiceState, job_id: str, user: str) -> JobSummary | None:
    """An idempotent retry: the job the client already created under this id."""
    with state.db.session() as s:
        job = s.get(Job, job_id)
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
        jid = ops.new_job_id(job_id)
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
    # iterations_per_frame raises the steps of long sequences: the limit holds for those too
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
            job = ops.create_job(state.db, state.store, state.queue, job_id=job_id,
                                 owner=user, frames=frames, config=config.to_dict(),
                                 name=name, source=source, ground_truth=gt,
                                 max_active=state.settings.max_active_jobs_per_user,
                                 max_stored=state.settings.max_stored_jobs_per_user,
                                 max_per_minute=state.settings.max_submits_per_minute)
            break
        except ops.QuotaExceeded as exc:
            raise HTTPException(409, str(exc)) from exc
        except ops.RateLimited as exc:
            raise _too_many(exc) from exc
        except ops.JobIdTaken:  # a concurrent retry of this submission won the id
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
                    "(.ply .obj .xyz .txt .csv .npy .pcd .las .laz)")],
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


# --------------------------------------------------------------------------- reading

@router.get("/jobs", response_model=JobList, tags=["jobs"], summary="List your jobs")
def list_jobs(
    state: State, user: User,
    status: Annotated[JobStatus | None, Query(description="only jobs in this state")] = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> JobList:
    """Newest first."""
    with state.db.session() as s:
        where = [Job.owner == user]
        if status is not None:
            where.append(Job.status == status)
        total = s.scalar(select(func.count()).select_from(Job).where(*where))
        rows = s.scalars(select(Job).where(*where).order_by(Job.created_at.desc(), Job.id)
                         .limit(limit).offset(offset))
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
        version = s.scalar(select(Job.updated_at).where(Job.id == job_id, Job.owner == user))
        if version is None:
            raise HTTPException(404, f"no job {job_id!r}")
        key = (job_id, frames, version)
        body = state.job_bodies.get(key)
        if body is None:
            loads = [selectinload(Job.loss_records), selectinload(Job.metrics)]
            if frames:
                loads.append(selectinload(Job.frames))
            job = s.scalar(select(Job).where(Job.id == job_id).options(*loads))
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
            job = ops.get_owned(s, job_id, user)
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


# --------------------------------------------------------------------------- actions

@router.post("/jobs/{job_id}/cancel", response_model=JobSummary, tags=["jobs"],
             summary="Stop a job (the worker stops within seconds)")
def cancel_job(job_id: str, state: State, user: User) -> JobSummary:
    with state.db.session() as s:
        _owned(state, s, job_id, user)
    try:
        job = ops.request_cancel(state.db, job_id)
    except ops.JobConflict as exc:
        raise HTTPException(409, str(exc)) from exc
    return summary(job)


@router.post("/jobs/{job_id}/restart", response_model=JobSummary, tags=["jobs"],
             summary="Queue a finished job again")
def restart_job(job_id: str, state: State, user: User) -> JobSummary:
    """Failed or canceled: resumes from its checkpoint. Succeeded: recomputed."""
    with state.db.session() as s:
        _owned(state, s, job_id, user)
    state.forget(job_id)
    try:
        job = ops.restart(state.db, state.store, state.queue, job_id)
    except ops.JobConflict as exc:
        raise HTTPException(409, str(exc)) from exc
    with state.db.session() as s:
        return summary(s.get(Job, job.id))


@router.delete("/jobs/{job_id}", status_code=204, tags=["jobs"],
               summary="Remove a job, its rows and its files")
def delete_job(job_id: str, state: State, user: User) -> Response:
    """A running job is stopped (its worker sees the row gone) and removed."""
    with state.db.session() as s:
        _owned(state, s, job_id, user)
    ops.delete(state.db, state.store, job_id)
    state.forget(job_id)
    return Response(status_code=204)


# --------------------------------------------------------------------------- results

SURFACE_ASSET_RE = asset_pattern(surface_only=True)


def tracked_correspondences(state: ServiceState, job_id: str, source: int, target: int
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Correspondences of a surface-less job (nricp, cc): input point i of frame k goes
    through its tracked point (correspondences.npz `track`) to where that point is in
    frame l (reconstruction.npz `points`). Returns those (N_k, 3) positions (user units)
    and the (N_k,) index of the nearest input point of frame l to each."""
    from scipy.spatial import cKDTree

    try:
        with np.load(state.store.path(job_id, "assets/correspondences.npz")) as z:
            offsets, track = z["offsets"], z["track"]
        with np.load(state.store.path(job_id, "assets/reconstruction.npz")) as z:
            tracked = np.asarray(z["points"][target])
        with np.load(state.store.path(job_id, "assets/input.npz")) as z:
            inputs = np.asarray(z[f"points_{target}"])
    except (OSError, KeyError) as exc:
        raise HTTPException(409, f"the job's tracked points are unreadable ({exc}); "
                                 "restart it") from exc
    points = tracked[track[int(offsets[source]):int(offsets[source + 1])]]
    _, nearest = cKDTree(inputs).query(points)
    return points, np.asarray(nearest, dtype=np.int64)


def _asset_job(state: ServiceState, job_id: str, user: str) -> Job:
    with state.db.session() as s:
        job = _owned(state, s, job_id, user)
    if job.status != JobStatus.succeeded:
        raise HTTPException(404, f"job is {job.status.value}: assets are written when it "
                                 "succeeds")
    return job


@router.get("/jobs/{job_id}/assets", response_model=list[str], tags=["results"],
            summary="Names of the job's assets")
def list_assets(job_id: str, state: State, user: User) -> list[str]:
    _asset_job(state, job_id, user)
    return state.list_assets(job_id)


@router.get("/jobs/{job_id}/assets/{name:path}", tags=["results"],
            response_class=FileResponse,
            responses={200: {"content": {"model/gltf-binary": {},
                                         "application/octet-stream": {}}}},
            summary="Download an asset (animation.glb, frames/{k}.glb, *.npz)")
def get_asset(job_id: str, name: str, state: State, user: User) -> Response:
    if not ASSET_RE.match(name):
        raise HTTPException(404, f"no asset {name!r}; assets are animation.glb, "
                                 "frames/{k}.glb, reconstruction.npz, input.npz, surface.npz, "
                                 "correspondences.npz, report.json")
    job = _asset_job(state, job_id, user)
    path = state.store.path(job_id, f"assets/{name}")
    if not path.is_file():
        if SURFACE_ASSET_RE.match(name) and not has_surface(job.method):
            have = ", ".join(state.list_assets(job_id))
            raise HTTPException(404, f"method {job.method} produces no surface, so no "
                                     f"{name}; its assets are {have}")
        if name.startswith("frames/"):
            raise HTTPException(404, f"no frame {name[7:-4]}: the job has frames "
                                     f"0..{job.n_frames - 1}")
        raise HTTPException(404, f"asset {name!r} is missing")
    media = {"glb": "model/gltf-binary", "json": "application/json"}.get(
        name.rsplit(".", 1)[-1], "application/octet-stream")
    filename = name.replace("/", "_")
    return FileResponse(path, media_type=media, filename=f"{job_id[:8]}_{filename}")


@router.get("/jobs/{job_id}/correspondences", tags=["results"],
            response_model=Correspondences,
            responses={200: {"content": {"application/x-npy": {}}}},
            summary="Where the input points of frame `source` go on surface `target`")
def get_correspondences(
    job_id: str, state: State, user: User,
    source: Annotated[int, Query(ge=0, le=10**6, description="frame k")],
    target: Annotated[int, Query(ge=0, le=10**6, description="frame l")],
    format: Annotated[str, Query(pattern="^(json|npy)$",
                                 description="json, or npy: an (N, 4) float64 array of "
                                             "x, y, z, nearest")] = "json",
) -> Any:
    """For each input point i of frame k: the point of surface l at the same atlas
    coordinates (patch, u, v), and the index of the input point of frame l nearest to it.
    Methods without a surface (nricp, cc): the position in frame l of the tracked point
    that input point i belongs to."""
    job = _asset_job(state, job_id, user)
    for name, k in (("source", source), ("target", target)):
        if k >= job.n_frames:
            raise HTTPException(422, f"{name}={k}: the job has frames 0..{job.n_frames - 1}")
    if has_surface(job.method):
        points, nearest = state.correspondences(job_id, source, target)
    else:
        points, nearest = tracked_correspondences(state, job_id, source, target)
    if format == "npy":
        buf = io.BytesIO()
        np.save(buf, np.column_stack([points.astype(np.float64), nearest.astype(np.float64)]))
        return Response(buf.getvalue(), media_type="application/x-npy")
    return Correspondences(source=source, target=target, n_points=len(points),
                           points=points.astype(float).round(6).tolist(),
                           nearest=nearest.astype(int).tolist())


# --------------------------------------------------------------------------- meta

@router.get("/samples", response_model=list[SampleInfo], tags=["meta"],
            summary="Built-in sample sequences (POST /jobs/from-sample)")
def list_samples(state: State, user: User) -> list[SampleInfo]:
    return [SampleInfo(name=n, description=d) for n, d in state.samples().items()]


@router.get("/parameters", tags=["meta"], summary="Every solver parameter: type, default, help")
def parameters(user: User) -> dict[str, Any]:
    from solver.config import METHODS, PRESETS, parameter_schema

    return {"methods": list(METHODS), "presets": list(PRESETS),
            "parameters": parameter_schema()}


@router.get("/info", response_model=Info, tags=["meta"])
def info(state: State, request: Request) -> Info:
    """Version, limits, methods; queue length, workers and device too for a valid
    token (or without auth)."""
    from solver.config import METHODS, PRESETS

    s = state.settings
    known = not state.auth.enabled or state.auth.resolve(
        request.headers.get("authorization", ""), request.query_params.get("token", ""))[0] \
        is not None
    return Info(
        version=solver.__version__, auth=state.auth.enabled,
        limits={"max_upload_bytes": s.max_upload_bytes, "max_frames": s.max_frames,
                "max_points": s.max_points, "max_iterations": s.max_iterations,
                "max_active_jobs_per_user": s.max_active_jobs_per_user,
                "max_stored_jobs_per_user": s.max_stored_jobs_per_user,
                "max_submits_per_minute": s.max_submits_per_minute,
                "max_job_s": int(s.max_job_s), "worker_memory_bytes": s.job_memory_bytes()},
        queue_length=state.queue_length() if known else None,
        workers=state.worker_names() if known else None,
        embedded_worker=(state.embedded_worker is not None) if known else None,
        device=state.device_report() if known else None,
        methods=list(METHODS), presets=list(PRESETS),
        statuses=[s.value for s in JobStatus], terminal_statuses=sorted(TERMINAL),
        frame_formats=sorted(FRAME_FORMATS), sequence_formats=sorted(SEQUENCE_FORMATS),
        assets={n: AssetInfo(description=a.description, surface=a.surface)
                for n, a in ASSETS.items()},
    )


@router.get("/health", response_model=Health, tags=["meta"])
def health(state: State) -> Response:
    """200 when the database answers, 503 otherwise."""
    try:
        with state.db.session() as s:
            s.execute(text("SELECT 1"))
        ok = True
    except Exception:
        ok = False
    body = Health(status="ok" if ok else "database unreachable", database=ok)
    return Response(body.model_dump_json(), status_code=200 if ok else 503,
                    media_type="application/json")

