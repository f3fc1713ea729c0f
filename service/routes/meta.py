"""What the server offers: samples, solver parameters, its facts and limits
(/info: versions, statuses, formats, assets), its health."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response

import solver
from service import queries
from service.db import TERMINAL, JobStatus
from service.routes.deps import State, User
from service.schemas import AssetInfo, Health, Info, SampleInfo
from solver.contracts import ASSETS, FRAME_FORMATS, SEQUENCE_FORMATS

router = APIRouter()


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
            queries.ping(s)
        ok = True
    except Exception:
        ok = False
    body = Health(status="ok" if ok else "database unreachable", database=ok)
    return Response(body.model_dump_json(), status_code=200 if ok else 503,
                    media_type="application/json")
