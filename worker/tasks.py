"""The Celery task `tcsr.run_job`: a thin wrapper that runs the solver on one job.

A message is a ticket to run one queued job: the worker claims the fairest
one (service.jobs.claim_next; the message's own unless another user's turn
comes first), with a lease whose fencing token every later write checks (the
row's progress, the checkpoints, the assets), so a redelivered or duplicated
message does no harm and a run whose job was taken over writes nothing more. It
runs `solver.run.run_reconstruction` with callbacks that write progress to the
row (at most every `progress_every_s`) and check the cancel flag, beats a
heartbeat, resumes from the run folder's checkpoint when there is one, then
writes the assets (GLBs, NPZ copies), the correspondence maps and the metrics,
and marks the job done, all in one transaction.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from celery import Celery, shared_task
from celery.signals import worker_shutting_down
from sqlalchemy import delete

from service.db import (
    CorrespondenceMap,
    Database,
    Job,
    JobStatus,
    LossRecord,
    Metric,
)
from service.jobs import claim_next, hold_lease, requeue_crashed
from service.queue import RUN_JOB, JobQueue, latest_app
from service.settings import Settings, get_settings
from service.store import ArtifactStore
from solver.contracts import COPIED_FILES, frame_glb_name
from solver.files import guarded_writes
from worker.child import JobProcess

log = logging.getLogger("tcsr.worker")


@dataclass
class WorkerContext:
    """What a worker process needs: settings, database, store (one per Celery app)."""

    settings: Settings
    db: Database
    store: ArtifactStore
    shutdown: threading.Event


_contexts: dict[int, WorkerContext] = {}
_contexts_lock = threading.Lock()


def context(app: Celery) -> WorkerContext:
    """The WorkerContext of a Celery app (settings from app.tcsr_settings)."""
    if getattr(app, "tcsr_settings", None) is None:
        app = latest_app() or app
    with _contexts_lock:
        ctx = _contexts.get(id(app))
        if ctx is None:
            settings = getattr(app, "tcsr_settings", None) or get_settings()
            db = Database(settings.resolved_database_url())
            db.migrate()
            ctx = WorkerContext(settings, db, ArtifactStore(settings.data_dir),
                                getattr(app, "tcsr_shutdown", None) or threading.Event())
            _contexts[id(app)] = ctx
        return ctx


def now() -> datetime:
    return datetime.now(UTC)


class LostJob(Exception):
    """The job was deleted or taken over by another worker while this one ran it."""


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
        self.lease = -1  # the fencing token this run claimed (service.jobs.claim_next)

    # ---------------------------------------------------------------- claiming
    def claim(self) -> Job | None:
        """Take a lease on the fairest job to run now (service.jobs.claim_next: usually
        the message's own; another user's where fairness says so); None when there is
        nothing to run (a duplicate message, a finished or canceled job)."""
        self._cancel_if_asked()
        job = claim_next(self.ctx.db, self.job_id, self.me, self.ctx.settings.stale_after_s)
        if job is None:
            log.info("job %s: nothing to run (running elsewhere, finished or canceled)",
                     self.job_id)
            return None
        if job.id != self.job_id:
            log.info("message of job %s runs job %s (its owner's turn)", self.job_id, job.id)
        self.job_id, self.lease = job.id, job.lease
        self._ran_before_s = float(job.elapsed_s or 0.0)
        self._clock = time.monotonic()
        return job

    def _cancel_if_asked(self) -> None:
        """A job whose worker died after a cancel was asked: canceled, not run again."""
        stale = now() - timedelta(seconds=self.ctx.settings.stale_after_s)
        with self.ctx.db.session() as s:
            job = s.get(Job, self.job_id, with_for_update=True)
            if (job is not None and job.cancel_requested and job.status == JobStatus.running
                    and job.heartbeat_at is not None and job.heartbeat_at < stale):
                job.status, job.stage, job.finished_at = JobStatus.canceled, "canceled", now()
                job.lease += 1

    def _ran_s(self) -> float:
        """Seconds this attempt has run so far (0 before the claim)."""
        return 0.0 if self._clock is None else time.monotonic() - self._clock

    def _record_elapsed(self, job: Job) -> None:
        """At the end of an attempt: elapsed_s is at least how long it ran (the solver's
        last progress report can be far older, e.g. a cancel before its first log)."""
        job.elapsed_s = max(float(job.elapsed_s or 0.0), self._ran_s())

    # ---------------------------------------------------------------- callbacks
    def _own(self, s) -> Job:
        """The job in session s while this run still holds its lease (LostJob if not)."""
        job = hold_lease(s, self.job_id, self.lease)
        if job is None:
            raise LostJob(self.job_id)
        return job

    @contextmanager
    def fenced(self) -> Iterator[None]:
        """The write guard of this run's files (solver.files): the rename happens in
        the transaction that checked the lease, or not at all (LostJob)."""
        with self.ctx.db.session() as s:
            self._own(s)
            yield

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
        p = self._pending
        if p is None and not self._history:
            return
        try:
            with self.ctx.db.session() as s:
                job = self._own(s)
                if p is not None:
                    pct = 99.0 * min(max(float(p.fraction), 0.0), 1.0)
                    job.progress = max(job.progress, round(pct, 3))  # never goes down
                    job.stage = str(p.stage)
                    job.iteration = int(p.iteration)
                    job.total_iterations = int(p.total)
                    if p.losses:
                        job.losses = {k: float(v) for k, v in p.losses.items()}
                    job.elapsed_s = float(p.elapsed_s)
                    job.eta_s = None if p.eta_s is None else float(p.eta_s)
                job.heartbeat_at = now()
                if self._history:
                    # after a resume the solver repeats iterations past the checkpoint:
                    # replace those rows rather than duplicating them
                    first = min(h["iteration"] for h in self._history)
                    s.execute(delete(LossRecord).where(LossRecord.job_id == self.job_id,
                                                       LossRecord.iteration >= first))
                    s.flush()
                    by_iter = {h["iteration"]: h for h in self._history}
                    s.add_all(LossRecord(job_id=self.job_id, **h) for h in by_iter.values())
        except LostJob:
            self._stop_reason = "lost"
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
        with self.ctx.db.session() as s:
            job = s.get(Job, self.job_id)
            if job is None or job.lease != self.lease:
                self._stop_reason = "lost"
            elif job.cancel_requested:
                self._stop_reason = "canceled"
        return self._stop_reason is not None

    def _beat(self) -> None:
        while not self._beat_stop.wait(self.ctx.settings.heartbeat_every_s):
            try:
                with self.ctx.db.session() as s:
                    self._own(s).heartbeat_at = now()
            except LostJob:
                self._stop_reason = "lost"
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
        if result == "lost":
            with self.ctx.db.session() as s:
                gone = s.get(Job, self.job_id) is None
            if gone:  # deleted while running: remove what the solver wrote since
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
            with guarded_writes(self.fenced):
                report = run_reconstruction(
                    frames, config, outdir, progress=self.progress,
                    should_stop=self.should_stop, resume=True, device=self.ctx.settings.device)
                self.flush()
                if self._stop_reason == "lost":
                    return "lost"
                self._set_stage("writing assets")
                surface = has_surface(config.method)
                self.write_assets(outdir, surface=surface)
            metrics = self.metrics(outdir, surface=surface) if job.has_ground_truth else {}
            return self.finish(report, metrics)
        except Cancelled:
            self.flush()
            return self._stopped()
        except LostJob:
            return "lost"
        except Exception as exc:
            log.exception("job %s failed", self.job_id)
            return self._fail(f"{type(exc).__name__}: {exc}")

    def _set_stage(self, stage: str) -> None:
        with self.ctx.db.session() as s:
            job = self._own(s)
            job.stage = stage
            job.heartbeat_at = now()

    def _stopped(self) -> str:
        reason = self._stop_reason or "canceled"
        if reason == "time limit":
            limit = self.ctx.settings.max_job_s
            return self._fail(f"the job ran past this server's time limit of {limit:g} s "
                              f"(TCSR_MAX_JOB_S); fewer iterations or a smaller sequence fit")
        if reason == "canceled":
            with self.ctx.db.session() as s:
                job = self._own(s)
                job.status, job.stage, job.finished_at = JobStatus.canceled, "canceled", now()
                job.eta_s = None
                self._record_elapsed(job)
            return "canceled"
        if reason == "shutdown":  # back in the queue: the next worker resumes it
            with self.ctx.db.session() as s:
                job = self._own(s)
                job.status, job.stage, job.worker = JobStatus.queued, "interrupted", None
                job.lease += 1  # given back: this run writes nothing more
                job.queued_at = now()
                self._record_elapsed(job)
            if self.requeue is not None:
                self.requeue()
        return reason

    def _fail(self, message: str) -> str:
        try:
            with self.ctx.db.session() as s:
                job = self._own(s)
                job.status, job.stage, job.finished_at = JobStatus.failed, "failed", now()
                job.error = message[:4000]
                job.eta_s = None
                self._record_elapsed(job)
        except LostJob:
            return "lost"
        return "failed"

    def write_assets(self, outdir, *, surface: bool = True) -> None:
        """GLBs (one per frame, one animated; only with a surface) and copies of the
        solver's files, atomically."""
        store = self.ctx.store
        if surface:
            from solver.gltf import animation_glb, frame_glb

            with np.load(outdir / "surface.npz") as z:
                grid, uv_axis, patch_ok = z["grid"], z["uv_axis"], z["patch_ok"]
            for k in range(grid.shape[0]):
                if self.ctx.shutdown.is_set():
                    raise LostJob(self.job_id)
                store.write_bytes(self.job_id, f"assets/{frame_glb_name(k)}",
                                  frame_glb(grid[k], uv_axis, patch_ok))
            store.write_bytes(self.job_id, "assets/animation.glb",
                              animation_glb(grid, uv_axis, patch_ok))
        for name in COPIED_FILES:
            if (outdir / name).is_file():
                store.copy_in(self.job_id, f"assets/{name}", outdir / name)

    def metrics(self, outdir, *, surface: bool = True) -> dict[str, float]:
        """The docs/evaluation.md metrics against the uploaded ground truth.

        Without a surface (nricp, cc) the tracked points of reconstruction.npz are
        scored the same way, but CD is left out: it is not defined there.
        """
        from solver.evaluation import evaluate_atlas, normalisation

        with np.load(self.ctx.store.path(self.job_id, "input/ground_truth.npz")) as z:
            gt = z["vertices"].astype(np.float64)
        with np.load(outdir / "reconstruction.npz") as z:
            pred = z["points"].astype(np.float64)
        centre, scale = normalisation(gt[0])
        scores = evaluate_atlas((pred - centre) / scale, (gt - centre) / scale, surface=surface)
        return {k: float(v) for k, v in scores.as_dict().items() if v is not None}

    def finish(self, report: dict, metrics: dict[str, float]) -> str:
        """Maps, metrics and the final state in one transaction.

        Atlas maps (patch, uv) go to the database; the baselines' maps (`track`, no
        atlas) stay in assets/correspondences.npz, which the API reads directly.
        """
        with np.load(self.ctx.store.path(self.job_id, "run/correspondences.npz")) as z:
            offsets = z["offsets"]
            atlas = "patch" in z.files and "uv" in z.files
            patch, uv = (z["patch"], z["uv"]) if atlas else (None, None)
        with self.ctx.db.session() as s:
            job = self._own(s)
            s.execute(delete(CorrespondenceMap).where(CorrespondenceMap.job_id == self.job_id))
            s.execute(delete(Metric).where(Metric.job_id == self.job_id))
            s.flush()
            for k in range(len(offsets) - 1 if atlas else 0):
                a, b = int(offsets[k]), int(offsets[k + 1])
                q = np.round(np.clip(uv[a:b], 0.0, 1.0) * 65535.0).astype("<u2")
                s.add(CorrespondenceMap(job_id=self.job_id, frame=k, n_points=b - a,
                                        patch=patch[a:b].astype("<i2").tobytes(),
                                        uv=q.tobytes()))
            s.add_all(Metric(job_id=self.job_id, name=n, value=v) for n, v in metrics.items())
            job.status, job.stage, job.progress = JobStatus.succeeded, "done", 100.0
            job.finished_at = now()
            job.eta_s = 0.0
            job.device = str(report.get("device", "")) or None
            job.quality = quality_summary(report)
            if report.get("wall_s") is not None:
                job.elapsed_s = max(job.elapsed_s, float(report["wall_s"]))
            self._record_elapsed(job)
        return "succeeded"


def quality_summary(report: dict) -> dict | None:
    """What the job's API answer carries of the report's quality section."""
    quality = report.get("quality")
    if not quality:
        return None
    return {"verdict": quality["verdict"], "reasons": quality["reasons"],
            "weak_frames": quality["weak_frames"], "strain": quality["strain"],
            "attempts": len(quality.get("attempts") or [1])}


@shared_task(name=RUN_JOB, bind=True, acks_late=True, reject_on_worker_lost=True,
             ignore_result=True)
def run_job(self, job_id: str) -> str:
    """Run job `job_id` (the message carries only the id; the row has the rest)."""
    ctx = context(self.app)
    app = latest_app() or self.app
    if getattr(app, "tcsr_job_process", False):
        return _run_in_child(app, ctx, job_id, self.request.hostname or "embedded")
    runner = JobRunner(ctx, job_id, self.request.hostname or "worker",
                       lambda: app.send_task(RUN_JOB, args=[runner.job_id],
                                             queue=ctx.settings.queue))
    result = runner.run()
    log.info("job %s: %s", runner.job_id, result)
    return result


_job_processes: dict[int, JobProcess] = {}


def _run_in_child(app: Celery, ctx: WorkerContext, job_id: str, worker_name: str) -> str:
    """The embedded worker's run of a job: in its child process (worker.child). A
    child that died takes its job's crash with it at once (requeued or failed)."""
    process = _job_processes.get(id(app))
    if process is None:
        process = _job_processes[id(app)] = JobProcess(ctx.settings,
                                                       nice=ctx.settings.embedded_nice)
        app.tcsr_on_stop.append(process.stop)
    result, pid = process.run(job_id, worker_name, ctx.shutdown)
    if result == "crashed":
        for requeued in requeue_crashed(ctx.db, JobQueue(ctx.settings, app),
                                        f"{worker_name}:{pid}:", ctx.settings.max_crashes):
            log.warning("job %s: its job process died; queued again", requeued)
    return result


@worker_shutting_down.connect
def _stop_running_jobs(**_: Any) -> None:
    """Warm shutdown (SIGTERM): running jobs checkpoint, go back to the queue, and stop."""
    with _contexts_lock:
        for ctx in _contexts.values():
            ctx.shutdown.set()
