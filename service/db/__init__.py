"""Database models and sessions shared by the service and the workers."""

from service.db.models import (
    ApiToken,
    Base,
    CorrespondenceMap,
    Frame,
    Job,
    LossRecord,
    Metric,
)
from service.db.session import Database
from service.status import TERMINAL, JobStatus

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
