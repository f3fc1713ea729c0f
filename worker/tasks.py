"""Running one job on a worker: JobRunner, a thin driver of the solver.

A message is a ticket to run one queued job: the runner claims the fairest
one (service.lifecycle.claim_next; the message's own unless another user's
turn comes first) and holds its lease (service.lifecycle.Lease), whose fencing
token every later write checks (the row's progress, the checkpoints, the
assets), so a redelivered or duplicated message does no harm and a run whose
job was taken over writes nothing more. It runs
`solver.run.run_reconstruction` with callbacks that write progress to the row
(at most every `progress_every_s`) and check the cancel flag, beats a
heartbeat, resumes from the run folder's checkpoint when there is one, then
writes the assets (GLBs, NPZ copies), the correspondence maps and the metrics,
and marks the job done, all in one transaction. The Celery task that makes a
runner is worker.app's.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service import lifecycle
from service.db import CorrespondenceMap, Database, Job, JobStatus
from service.lifecycle import Lease, LostJob
from service.settings import Settings
from service.store import ArtifactStore
from solver.contracts import COPIED_FILES
from solver.files import guarded_writes
from solver.outputs import encode_map, glb_assets, score

log = logging.getLogger("tcsr.worker")

LOST = "lost"  # a run's end when its job was deleted or taken over


@dataclass
class WorkerContext:
    """What a worker process needs: settings, database, store, its shutdown flag."""

    settings: Settings
    db: Database
    store: ArtifactStore
    shutdown: threading.Event


class JobRunner:
    """Runs one job on this worker; see the module docstring."""

    def __init__(self, ctx: WorkerContext, job_id: str, worker_name: str,
                 requeue: Callable[[], None] | None = None) -> None:
        self.ctx = ctx
        self.requeue = requeue
        self.job_id = job_id
        self.me = f"{worker_name}:{os.getpid()}:{threading.get_ident()}"
        self._last_write = 0.0
        self._last_check = 0.0
        self._stop_reason: str | None = None
        self._ran_before_s = 0.0  # the job's elapsed_s when this attempt claimed it
        self._history: list[dict[str, Any]] = []
        self._pending: Any = None
        self._beat_stop = threading.Event()
        self._clock: float | None = None  # time.monotonic() when this attempt began
        self.lease: Lease | None = None  # this run's hold on the job, from the claim

    # ---------------------------------------------------------------- claiming
    def claim(self) -> Job | None:
        """Take a lease on the fairest job to run now (service.lifecycle.claim_next:
        usually the message's own; another user's where fairness says so); None when
        there is nothing to run (a duplicate message, a finished or canceled job)."""
        settings = self.ctx.settings
        lifecycle.cancel_abandoned(self.ctx.db, self.job_id, settings.stale_after_s)
        job = lifecycle.claim_next(self.ctx.db, self.job_id, self.me, settings.stale_after_s)
        if job is None:
            log.info("job %s: nothing to run (running elsewhere, finished or canceled)",
                     self.job_id)
            return None
        if job.id != self.job_id:
            log.info("message of job %s runs job %s (its owner's turn)", self.job_id, job.id)
        self.job_id = job.id
        self.lease = Lease(self.ctx.db, job.id, job.lease)
        self._ran_before_s = float(job.elapsed_s or 0.0)
        self._clock = time.monotonic()
        return job

    def _ran_s(self) -> float:
        """Seconds this attempt has run so far (0 before the claim)."""
        return 0.0 if self._clock is None else time.monotonic() - self._clock

    # ---------------------------------------------------------------- callbacks
    def progress(self, p: Any) -> None:
        """Progress callback of the solver (solver.run.Progress)."""
        entry = {"iteration": int(p.iteration), "elapsed_s": float(p.elapsed_s),
                 "losses": {k: float(v) for k, v in (p.losses or {}).items()}}
        if entry["losses"]:
            self._history.append(entry)
        self._pending = p
        if time.monotonic() - self._last_write >= self.ctx.settings.progress_every_s:
            self.flush()

    def flush(self) -> None:
        """Write the latest progress and the buffered loss history to the row."""
        if self._pending is None and not self._history:
            return
        try:
            self.lease.progress(self._pending, self._history)
        except LostJob:
            self._stop_reason = LOST
        self._history.clear()
        self._pending = None
        self._last_write = time.monotonic()

    def should_stop(self) -> bool:
        """Stop callback of the solver: cancel flag, job deleted or taken over, shutdown,
        the job's time limit (settings.max_job_s over all its attempts)."""
        if self._stop_reason is not None:
            return True
        if self.ctx.shutdown.is_set():
            self._stop_reason = "shutdown"
            return True
        limit = self.ctx.settings.max_job_s
        if limit and self._ran_before_s + self._ran_s() > limit:
            self._stop_reason = "time limit"
            return True
        if time.monotonic() - self._last_check < 0.5:
            return False
        self._last_check = time.monotonic()
        self._stop_reason = self.lease.stop_asked()
        return self._stop_reason is not None

    def _beat(self) -> None:
        while not self._beat_stop.wait(self.ctx.settings.heartbeat_every_s):
            try:
                self.lease.beat()
            except LostJob:
                self._stop_reason = LOST
                return
            except Exception:
                log.exception("job %s: heartbeat failed", self.job_id)

    # ---------------------------------------------------------------- running
    def run(self) -> str:
        """Run the job to its end; returns the final status (or 'skipped'/'lost')."""
        job = self.claim()
        if job is None:
            return "skipped"
        beat = threading.Thread(target=self._beat, name=f"beat-{self.job_id[:8]}", daemon=True)
        beat.start()
        try:
            result = self._run(job)
        finally:
            self._beat_stop.set()
            beat.join(5)
        if result == LOST and self.lease.deleted():
            # deleted while running: remove what the solver wrote since
            self.ctx.store.delete_job(self.job_id)
        return result

    def _run(self, job: Job) -> str:
        from solver.config import SolverConfig, has_surface
        from solver.run import Cancelled, run_reconstruction
        from solver.threads import job_threads, use_threads

        settings = self.ctx.settings
        use_threads(job_threads(settings.worker_concurrency, settings.solver_threads))

        store = self.ctx.store
        outdir = store.path(self.job_id, "run")
        outdir.mkdir(parents=True, exist_ok=True)
        try:
            frames = store.load_frames(self.job_id)
            config = SolverConfig.from_dict(job.config)
            with guarded_writes(self.lease.fenced):
                report = run_reconstruction(
                    frames, config, outdir, progress=self.progress,
                    should_stop=self.should_stop, resume=True, device=self.ctx.settings.device)
                self.flush()
                if self._stop_reason == LOST:
                    return LOST
                self.lease.set_stage("writing assets")
                surface = has_surface(config.method)
                self.write_assets(outdir, surface=surface)
            metrics = self.metrics(outdir) if job.has_ground_truth else {}
            return self.finish(report, metrics)
        except Cancelled:
            self.flush()
            return self._stopped()
        except LostJob:
            return LOST
        except Exception as exc:
            log.exception("job %s failed", self.job_id)
            return self._fail(f"{type(exc).__name__}: {exc}")

    def _stopped(self) -> str:
        """The end of a run the solver stopped (should_stop): its reason decides."""
        reason = self._stop_reason or JobStatus.canceled.value
        if reason == "time limit":
            limit = self.ctx.settings.max_job_s
            return self._fail(f"the job ran past this server's time limit of {limit:g} s "
                              f"(TCSR_MAX_JOB_S); fewer iterations or a smaller sequence fit")
        try:
            if reason == JobStatus.canceled:
                self.lease.cancel(self._ran_s())
                return JobStatus.canceled.value
            if reason == "shutdown":  # back in the queue: the next worker resumes it
                self.lease.give_back(self._ran_s())
                if self.requeue is not None:
                    self.requeue()
        except LostJob:
            return LOST
        return reason

    def _fail(self, message: str) -> str:
        try:
            self.lease.fail(message, self._ran_s())
        except LostJob:
            return LOST
        return JobStatus.failed.value

    # ---------------------------------------------------------------- results
    def write_assets(self, outdir, *, surface: bool = True) -> None:
        """GLBs (one per frame, one animated; only with a surface) and copies of the
        solver's files, atomically."""
        store = self.ctx.store
        if surface:
            for name, data in glb_assets(outdir):
                if self.ctx.shutdown.is_set():
                    raise LostJob(self.job_id)
                store.write_bytes(self.job_id, f"assets/{name}", data)
        for name in COPIED_FILES:
            if (outdir / name).is_file():
                store.copy_in(self.job_id, f"assets/{name}", outdir / name)

    def metrics(self, outdir) -> dict[str, float]:
        """The docs/evaluation.md metrics against the uploaded ground truth
        (solver.outputs.score; without a surface CD is left out)."""
        with np.load(self.ctx.store.path(self.job_id, "input/ground_truth.npz")) as z:
            gt = z["vertices"]
        return {k: float(v) for k, v in score(outdir, gt).as_dict().items() if v is not None}

    def finish(self, report: dict, metrics: dict[str, float]) -> str:
        """Maps, metrics and the final state in one transaction (Lease.finish)."""
        maps = correspondence_rows(
            self.job_id, self.ctx.store.path(self.job_id, "run/correspondences.npz"))
        self.lease.finish(maps=maps, metrics=metrics,
                          device=str(report.get("device", "")) or None,
                          quality=quality_summary(report), wall_s=report.get("wall_s"),
                          ran_s=self._ran_s())
        return JobStatus.succeeded.value


def correspondence_rows(job_id: str, path: Path) -> list[CorrespondenceMap]:
    """The database rows of a run's correspondence maps (`path`: its
    correspondences.npz): one per frame k, encoded by solver.outputs.encode_map.

    Atlas maps (patch, uv) only: the baselines' maps (`track`, no atlas) stay in
    assets/correspondences.npz, which the API reads directly (no rows).
    """
    with np.load(path) as z:
        offsets = z["offsets"]
        atlas = "patch" in z.files and "uv" in z.files
        patch, uv = (z["patch"], z["uv"]) if atlas else (None, None)
    rows = []
    for k in range(len(offsets) - 1 if atlas else 0):
        a, b = int(offsets[k]), int(offsets[k + 1])
        patch_bytes, uv_bytes = encode_map(patch[a:b], uv[a:b])
        rows.append(CorrespondenceMap(job_id=job_id, frame=k, n_points=b - a,
                                      patch=patch_bytes, uv=uv_bytes))
    return rows


def quality_summary(report: dict) -> dict | None:
    """What the job's API answer carries of the report's quality section."""
    quality = report.get("quality")
    if not quality:
        return None
    return {"verdict": quality["verdict"], "reasons": quality["reasons"],
            "weak_frames": quality["weak_frames"], "strain": quality["strain"],
            "attempts": len(quality.get("attempts") or [1])}
