"""Database models and sessions shared by the service and the workers."""

from service.db.models import (
    TERMINAL,
    ApiToken,
    Base,
    CorrespondenceMap,
    Frame,
    Job,
    JobStatus,
    LossRecord,
    Metric,
)
from service.db.session import Database

__all__ = [
    "TERMINAL",
    "ApiToken",
    "Base",
    "CorrespondenceMap",
    "Database",
    "Frame",
    "Job",
    "JobStatus",
    "LossRecord",
    "Metric",
]
