"""A job row as the API answers it: the list view (JobSummary) and the full view
(JobDetail), with the links to its other routes."""

from __future__ import annotations

from service.db import Job, JobStatus
from service.routes.deps import PREFIX
from service.schemas import FrameInfo, JobDetail, JobSummary, LossPoint, Timings
from service.state import ServiceState
from solver.contracts import ANIMATION_GLB


def _links(job_id: str) -> dict[str, str]:
    base = f"{PREFIX}/jobs/{job_id}"
    return {"self": base, "events": f"{base}/events", "cancel": f"{base}/cancel",
            "restart": f"{base}/restart", "assets": f"{base}/assets",
            "animation": f"{base}/assets/{ANIMATION_GLB}",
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
