"""SQLAlchemy 2 models: one definition of a job for the API and the workers.

The job row is the record of truth for a job's lifecycle
(queued -> running -> succeeded | failed | canceled); the Celery message
carries only the job id.
"""

from __future__ import annotations

from datetime import UTC, datetime

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from service.status import JobStatus


def utcnow() -> datetime:
    """Timezone-aware now (UTC)."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator):
    """A UTC timestamp: stored naive (the same on SQLite and PostgreSQL), read back aware."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is not None:
            value = value.astimezone(UTC).replace(tzinfo=None)
        return value

    def process_result_value(self, value, dialect):
        return None if value is None else value.replace(tzinfo=UTC)


class Base(DeclarativeBase):
    """Declarative base of every table."""


class Job(Base):
    """One reconstruction request and its live state."""

    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    owner: Mapped[str] = mapped_column(String(128), index=True)
    name: Mapped[str] = mapped_column(String(256), default="")
    status: Mapped[JobStatus] = mapped_column(
        Enum(JobStatus, name="job_status", native_enum=False, length=16),
        default=JobStatus.queued, index=True)
    method: Mapped[str] = mapped_column(String(32))
    preset: Mapped[str] = mapped_column(String(32))
    config: Mapped[dict] = mapped_column(JSON)
    source: Mapped[str] = mapped_column(String(512), default="")
    n_frames: Mapped[int] = mapped_column(Integer)
    n_points: Mapped[int] = mapped_column(Integer)
    has_ground_truth: Mapped[bool] = mapped_column(Boolean, default=False)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    stage: Mapped[str] = mapped_column(String(32), default="queued")
    iteration: Mapped[int] = mapped_column(Integer, default=0)
    total_iterations: Mapped[int] = mapped_column(Integer, default=0)
    losses: Mapped[dict] = mapped_column(JSON, default=dict)
    eta_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    elapsed_s: Mapped[float] = mapped_column(Float, default=0.0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    # Runs that ended with their worker gone (killed, crashed): at settings.max_crashes
    # the job fails instead of going back to the queue (service.lifecycle).
    crashes: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    worker: Mapped[str | None] = mapped_column(String(256), nullable=True)
    # The fencing token of the job's lease: every claim and every takeover (a stale
    # or lost worker's job sent again) adds one; a run writes only while the row
    # still holds the token it claimed (service.lifecycle.Lease).
    lease: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    device: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # The result's quality report (solver.quality): verdict, reasons, weak frames.
    quality: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # When the job was last sent to the broker (service.lifecycle.requeue_lost).
    queued_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    updated_at: Mapped[datetime] = mapped_column(
        UTCDateTime(), default=utcnow, onupdate=utcnow)

    frames: Mapped[list[Frame]] = relationship(
        back_populates="job", cascade="all, delete-orphan", passive_deletes=True,
        order_by="Frame.index")
    metrics: Mapped[list[Metric]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True)
    loss_records: Mapped[list[LossRecord]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True, order_by="LossRecord.iteration")
    maps: Mapped[list[CorrespondenceMap]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True)

    __table_args__ = (Index("ix_jobs_owner_created", "owner", "created_at"),)


class Frame(Base):
    """One input frame of a job: its point count and bounding box (user units)."""

    __tablename__ = "frames"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    n_points: Mapped[int] = mapped_column(Integer)
    bbox_min: Mapped[list] = mapped_column(JSON)
    bbox_max: Mapped[list] = mapped_column(JSON)

    job: Mapped[Job] = relationship(back_populates="frames")
    __table_args__ = (UniqueConstraint("job_id", "index", name="uq_frames_job_index"),)


class CorrespondenceMap(Base):
    """Frame k's map: each input point's atlas coordinates, stored compactly.

    `patch` is little-endian int16 (N,), `uv` little-endian uint16 (N, 2) holding
    round(u * 65535) (resolution 1.5e-5 of the unit square).
    """

    __tablename__ = "correspondence_maps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    frame: Mapped[int] = mapped_column(Integer)
    n_points: Mapped[int] = mapped_column(Integer)
    patch: Mapped[bytes] = mapped_column(LargeBinary)
    uv: Mapped[bytes] = mapped_column(LargeBinary)
    __table_args__ = (UniqueConstraint("job_id", "frame", name="uq_maps_job_frame"),)


class Metric(Base):
    """One evaluation metric of a finished job (units of docs/evaluation.md)."""

    __tablename__ = "metrics"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(64))
    value: Mapped[float] = mapped_column(Float)
    __table_args__ = (UniqueConstraint("job_id", "name", name="uq_metrics_job_name"),)


class LossRecord(Base):
    """The losses at one iteration (for plotting); one row per (job, iteration)."""

    __tablename__ = "loss_records"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    iteration: Mapped[int] = mapped_column(Integer)
    elapsed_s: Mapped[float] = mapped_column(Float)
    losses: Mapped[dict] = mapped_column(JSON)
    __table_args__ = (UniqueConstraint("job_id", "iteration", name="uq_losses_job_iteration"),)


class ApiToken(Base):
    """An API token (stored as its SHA-256) and the user it authenticates."""

    __tablename__ = "api_tokens"

    token_sha256: Mapped[str] = mapped_column(String(64), primary_key=True)
    user: Mapped[str] = mapped_column(String(128), index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
