"""A finished job's assets (solver.contracts.ASSETS): their names and downloads."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, Response

from service.routes.deps import State, User, succeeded
from solver.config import has_surface
from solver.contracts import ASSETS, asset_pattern, frame_of_glb

router = APIRouter()
ASSET_RE = asset_pattern()
SURFACE_ASSET_RE = asset_pattern(surface_only=True)


@router.get("/jobs/{job_id}/assets", response_model=list[str], tags=["results"],
            summary="Names of the job's assets")
def list_assets(job_id: str, state: State, user: User) -> list[str]:
    succeeded(state, job_id, user)
    return state.list_assets(job_id)


@router.get("/jobs/{job_id}/assets/{name:path}", tags=["results"],
            response_class=FileResponse,
            responses={200: {"content": {"model/gltf-binary": {},
                                         "application/octet-stream": {}}}},
            summary="Download an asset (animation.glb, frames/{k}.glb, *.npz)")
def get_asset(job_id: str, name: str, state: State, user: User) -> Response:
    if not ASSET_RE.match(name):
        raise HTTPException(404, f"no asset {name!r}; assets are {', '.join(ASSETS)}")
    job = succeeded(state, job_id, user)
    path = state.store.path(job_id, f"assets/{name}")
    if not path.is_file():
        if SURFACE_ASSET_RE.match(name) and not has_surface(job.method):
            have = ", ".join(state.list_assets(job_id))
            raise HTTPException(404, f"method {job.method} produces no surface, so no "
                                     f"{name}; its assets are {have}")
        frame = frame_of_glb(name)
        if frame is not None:
            raise HTTPException(404, f"no frame {frame}: the job has frames "
                                     f"0..{job.n_frames - 1}")
        raise HTTPException(404, f"asset {name!r} is missing")
    media = {"glb": "model/gltf-binary", "json": "application/json"}.get(
        name.rsplit(".", 1)[-1], "application/octet-stream")
    filename = name.replace("/", "_")
    return FileResponse(path, media_type=media, filename=f"{job_id[:8]}_{filename}")
