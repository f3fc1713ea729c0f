"""One settings object for the service and the workers (env prefix TCSR_).

Defaults give the embedded set-up: SQLite file and artifact directory under
`data_dir`, Celery's in-memory broker, no auth on loopback. For scale set
TCSR_DATABASE_URL (PostgreSQL), TCSR_BROKER_URL (Redis) and a shared
TCSR_DATA_DIR on every machine.
"""

from __future__ import annotations

import ipaddress
import os
from functools import lru_cache
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit, urlunsplit

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the API and the workers read from the environment."""

    model_config = SettingsConfigDict(env_prefix="TCSR_", extra="ignore")

    data_dir: Path = Field(Path("data"), description="artifact store root (inputs, runs, GLBs)")
    database_url: str = Field("", description="SQLAlchemy URL; default sqlite:///DATA_DIR/tcsr.db")
    broker_url: str = Field("memory://", description="Celery broker; memory:// = in-process")
    queue: str = Field("tcsr", description="Celery queue the API sends jobs to")
    host: str = "127.0.0.1"
    port: int = 8000
    auth: Literal["auto", "on", "off"] = Field(
        "auto", description="auto: no auth when listening on loopback only, tokens otherwise")
    tokens: str = Field("", description="API tokens, 'user:token,user2:token2'")
    loopback_hosts: str = Field(
        "localhost,127.0.0.1,::1", description="without auth (loopback), the Host names "
        "requests may carry and the Origins of state-changing requests (service.origin)")
    web_dir: Path | None = Field(
        None, description="built front end served at /; default web/dist, else web/")
    device: str = Field("auto", description="solver device for workers (auto, cpu, cuda)")
    worker_concurrency: int = Field(
        1, ge=1, le=256, description="jobs one `tcsr worker` runs at once (its --concurrency); "
        "the embedded worker runs one")
    embedded_job_process: bool = Field(
        True, description="the embedded worker runs its jobs in a child process of "
        "`tcsr serve` (worker.child), so the optimiser does not share the API's process")
    embedded_nice: int = Field(
        10, ge=0, le=19, description="CPU niceness of that child: the API answers first "
        "when both want the cores")
    solver_threads: int = Field(
        0, ge=0, le=1024, description="CPU threads a job uses; 0: the cores the worker may "
        "run on divided by worker_concurrency (solver.threads)")
    # limits
    max_upload_bytes: int = 512 * 1024**2
    max_ground_truth_bytes: int = Field(
        256 * 1024**2, ge=1024, description="what an uploaded ground truth's arrays may "
        "expand to (bytes; it is checked before it is read)")
    max_frames: int = 1000
    max_total_points: int = Field(
        50_000_000, ge=100, description="points an upload may hold over all its frames "
        "(before subsampling; reading stops at the frame that passes it)")
    parse_workers: int = Field(
        2, ge=1, le=64, description="uploads read at once, each in a child process of "
        "its own (further ones wait)")
    parse_memory_bytes: int = Field(
        3 * 1024**3, ge=256 * 1024**2, description="address space a child reading an "
        "upload may use (bytes; past it the upload gets a 413)")
    max_points: int = 1_000_000
    max_iterations: int = 1_000_000
    max_active_jobs_per_user: int = 100
    max_stored_jobs_per_user: int = Field(
        1000, ge=1, description="jobs a user may keep, finished ones included")
    max_submits_per_minute: int = Field(
        30, ge=1, description="jobs a user may submit in any 60 seconds (HTTP 429 beyond, "
        "with Retry-After)")
    max_job_s: float = Field(
        24 * 3600.0, ge=0, description="wall-clock seconds a job may run over all its "
        "attempts before it fails (0: no limit)")
    worker_memory_bytes: int = Field(
        0, ge=0, description="memory one job may use on a worker (bytes); 0: this "
        "machine's (its physical memory, or its cgroup's limit if lower). A job whose "
        "estimate (solver.budget) is larger is refused at submit")
    worker_speed: float = Field(
        1.0, gt=0, le=10_000, description="the workers' speed relative to the 2-core CPU "
        "that solver.budget's step times come from (a GPU worker: 10 or more); a job "
        "whose estimated time / speed is above max_job_s is refused at submit")
    max_crashes: int = Field(3, ge=1, description=(
        "runs of one job that may end with their worker gone (killed for memory, "
        "crashed) before the job fails instead of being queued again"))
    # worker behaviour
    progress_every_s: float = 1.0
    heartbeat_every_s: float = 5.0
    stale_after_s: float = 120.0
    reaper_every_s: float = 30.0
    requeue_lost_after_s: float = Field(
        300.0, ge=0, description="a job queued this long that the broker does not hold "
        "is sent again (its message was lost); 0: never")
    visibility_timeout_s: int = 7 * 24 * 3600
    events_poll_s: float = 0.5

    def resolved_database_url(self) -> str:
        """The database URL, defaulting to a SQLite file in the data directory."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'tcsr.db').resolve()}"

    def job_memory_bytes(self) -> int:
        """worker_memory_bytes, or (0) what this machine can give one process."""
        if self.worker_memory_bytes:
            return self.worker_memory_bytes
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        try:
            limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        except OSError:
            limit = "max"
        return min(physical, int(limit)) if limit.isdigit() else physical

    def token_map(self) -> dict[str, str]:
        """token -> user name, parsed from `tokens`; raises ValueError on a bad entry."""
        out: dict[str, str] = {}
        for entry in filter(None, (e.strip() for e in self.tokens.split(","))):
            user, sep, token = entry.partition(":")
            if not sep or not user or not token:
                raise ValueError(f"TCSR_TOKENS entry {entry!r} is not 'user:token'")
            out[token] = user
        return out

    def auth_enabled(self, host: str | None = None) -> bool:
        """Whether requests need a token: `auth`, or for auto, whether host is non-loopback."""
        if self.auth == "on":
            return True
        if self.auth == "off":
            return False
        return not is_loopback(host or self.host)


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and localhost."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()


def masked(url: str) -> str:
    """A URL with its password replaced by *** (for logs and the console)."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    user = parts.username or ""
    host = parts.hostname or ""
    if ":" in host:  # an IPv6 literal
        host = f"[{host}]"
    netloc = f"{user}:***@{host}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))
