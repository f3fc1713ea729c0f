"""Request and response bodies of the HTTP API (pydantic)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.status import JobStatus


class ErrorBody(BaseModel):
    """Every 4xx/5xx answer: what went wrong, in words."""

    detail: str = Field(description="the problem, naming the field, file or frame at fault")


class Timings(BaseModel):
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    heartbeat_at: datetime | None = None
    elapsed_s: float = Field(0.0, description="optimisation time so far, seconds")
    eta_s: float | None = Field(None, description="estimated seconds left, when known")


class LossPoint(BaseModel):
    iteration: int
    elapsed_s: float
    losses: dict[str, float]


class FrameInfo(BaseModel):
    index: int
    n_points: int
    bbox_min: list[float]
    bbox_max: list[float]


class Quality(BaseModel):
    """The result's quality report without ground truth (solver.quality)."""

    verdict: Literal["good", "check", "poor"] = Field(
        description="good; check: some frames are weak; poor: frames are likely broken")
    reasons: list[str]
    weak_frames: list[int] = Field(description="frames whose verdict is not good")
    strain: float = Field(description="the worst frame's seam strain (protocol units)")
    attempts: int = Field(description="training attempts the run took (recovery)")


class JobSummary(BaseModel):
    """A job as listed: state and progress, no history."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    name: str
    status: JobStatus
    method: str
    preset: str
    n_frames: int
    n_points: int = Field(description="input points over all frames")
    progress: float = Field(ge=0, le=100, description="percent, never decreases within a run")
    stage: str
    iteration: int
    total_iterations: int
    losses: dict[str, float] = Field(description="latest losses")
    error: str | None = None
    cancel_requested: bool = False
    attempts: int
    has_ground_truth: bool
    quality: Quality | None = Field(None, description="when the job has succeeded")
    timings: Timings
    links: dict[str, str]


class JobDetail(JobSummary):
    """A job in full: configuration, loss history, metrics, frames, assets."""

    config: dict[str, Any]
    source: str
    worker: str | None = None
    device: str | None = None
    loss_history: list[LossPoint]
    metrics: dict[str, float]
    frames: list[FrameInfo] | None = Field(None, description="with ?frames=true")
    assets: list[str] = Field(description="asset names ready for download")


class JobList(BaseModel):
    items: list[JobSummary]
    total: int
    limit: int
    offset: int


class SampleInfo(BaseModel):
    name: str
    description: str = ""


class FromSample(BaseModel):
    """Create a job from one of the built-in sample sequences."""

    model_config = ConfigDict(extra="forbid")

    sample: str = Field(description="a name from GET /samples")
    method: str = "our"
    preset: str = "fast"
    name: str | None = Field(None, max_length=256)
    job_id: str | None = Field(None, description="client-chosen UUID (idempotent retries)")
    params: dict[str, Any] = Field(default_factory=dict, description="solver overrides")
    sample_options: dict[str, Any] = Field(
        default_factory=dict, description="keyword arguments of the sample generator")


class Correspondences(BaseModel):
    source: int
    target: int
    n_points: int
    points: list[list[float]] = Field(description="(N_source, 3) points on surface `target`")
    nearest: list[int] = Field(description="(N_source,) index of the nearest input point of target")


class AssetInfo(BaseModel):
    description: str
    surface: bool = Field(description="only methods with a surface (atlas methods) have it")


class Info(BaseModel):
    """What the service is. With auth on, the deployment's details (queue length,
    workers, device) only for a valid token: null for anonymous requests."""

    version: str
    auth: bool
    limits: dict[str, int]
    queue_length: int | None
    workers: list[str] | None
    embedded_worker: bool | None
    device: str | None
    methods: list[str]
    presets: list[str]
    statuses: list[str] = Field(description="every job status, in lifecycle order")
    terminal_statuses: list[str] = Field(description="the statuses a job ends in")
    frame_formats: list[str] = Field(description="file extensions of one frame "
                                     "(a folder or zip of them is a sequence)")
    sequence_formats: list[str] = Field(description="file extensions of a whole sequence")
    assets: dict[str, AssetInfo] = Field(description="result names ('frames/{k}.glb': frame "
                                         "k's surface) -> what they are")


class Health(BaseModel):
    status: str
    database: bool
