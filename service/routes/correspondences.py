"""Where the input points of one frame of a finished job go in another frame."""

from __future__ import annotations

import io
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response

from service.routes.deps import State, User, succeeded
from service.schemas import Correspondences
from service.state import ServiceState
from solver.config import has_surface

router = APIRouter()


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
    job = succeeded(state, job_id, user)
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
