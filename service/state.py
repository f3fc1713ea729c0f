"""What the API's routes share: settings, database, store, queue, auth, caches."""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import Any

import numpy as np
from fastapi import Request
from sqlalchemy.exc import SQLAlchemyError

from service import queries
from service.auth import Authenticator
from service.db import CorrespondenceMap, Database
from service.parsing import UploadParser
from service.queue import JobQueue
from service.settings import Settings
from service.store import ArtifactStore
from service.uploads import limits_from
from solver.outputs import decode_map


class BodyCache:
    """A small thread-safe LRU of serialised answers (bytes) by key."""

    def __init__(self, size: int = 256) -> None:
        self.size = size
        self._items: OrderedDict[Any, bytes] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Any) -> bytes | None:
        with self._lock:
            body = self._items.get(key)
            if body is not None:
                self._items.move_to_end(key)
            return body

    def put(self, key: Any, body: bytes) -> None:
        with self._lock:
            self._items[key] = body
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)


class ServiceState:
    """One service instance: its settings and the objects built from them."""

    def __init__(self, settings: Settings, *, host: str | None = None) -> None:
        self.settings = settings
        self.db = Database(settings.resolved_database_url())
        self.store = ArtifactStore(settings.data_dir)
        self.queue = JobQueue(settings)
        self.auth = Authenticator(settings.auth_enabled(host), settings.token_map(), self.db)
        self.embedded_worker: Any = None  # set by create_app when it runs one
        self.parser = UploadParser(settings.parse_workers, settings.parse_memory_bytes)
        self._cache: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self.job_bodies = BodyCache()  # GET /jobs/{id} by (id, frames, updated_at)
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ assets
    def list_assets(self, job_id: str) -> list[str]:
        """Asset names present under the job's assets/ folder (frames in order)."""
        root = self.store.path(job_id, "assets")
        if not root.is_dir():
            return []
        names = [p.relative_to(root).as_posix() for p in root.rglob("*")
                 if p.is_file() and not p.name.startswith(".part-")]
        return sorted(names, key=lambda n: (n.count("/"), len(n), n))

    def _arrays(self, job_id: str) -> dict[str, Any]:
        """Surface grid, inputs and maps of a finished job (a small LRU cache)."""
        with self._lock:
            if job_id in self._cache:
                self._cache.move_to_end(job_id)
                return self._cache[job_id]
        with np.load(self.store.path(job_id, "assets/surface.npz")) as z:
            grid = np.asarray(z["grid"])
        with np.load(self.store.path(job_id, "assets/input.npz")) as z:
            n = len([k for k in z.files if k.startswith("points_")])
            inputs = [np.asarray(z[f"points_{k}"]) for k in range(n)]
        with self.db.session() as s:
            rows = sorted(s.query(CorrespondenceMap).filter_by(job_id=job_id).all(),
                          key=lambda r: r.frame)
            decoded = [decode_map(r.patch, r.uv) for r in rows]
        patches, uvs = [p for p, _ in decoded], [uv for _, uv in decoded]
        offsets = np.concatenate([[0], np.cumsum([len(p) for p in patches])]).astype(np.int64)
        from solver.correspondence import CorrespondenceMaps

        maps = CorrespondenceMaps(offsets=offsets,
                                  patch=np.concatenate(patches).astype(np.int16),
                                  uv=np.concatenate(uvs).astype(np.float32))
        entry = {"grid": grid, "inputs": inputs, "maps": maps}
        with self._lock:
            self._cache[job_id] = entry
            while len(self._cache) > 4:
                self._cache.popitem(last=False)
        return entry

    def forget(self, job_id: str) -> None:
        """Drop a job from the cache (deleted or restarted)."""
        with self._lock:
            self._cache.pop(job_id, None)

    def correspondences(self, job_id: str, source: int, target: int
                        ) -> tuple[np.ndarray, np.ndarray]:
        """(N_source, 3) points on surface `target`, (N_source,) nearest input indices there."""
        from solver.correspondence import map_frame

        a = self._arrays(job_id)
        return map_frame(a["maps"], a["grid"], a["inputs"], source, target)

    # ------------------------------------------------------------------ samples
    def samples(self) -> dict[str, str]:
        """Sample name -> description (solver.samples)."""
        from solver import samples

        docs = getattr(samples, "DESCRIPTIONS", {})
        return {name: docs.get(name, f"synthetic '{name}' sequence with ground truth")
                for name in samples.SAMPLES}

    def sample_names(self) -> list[str]:
        return list(self.samples())

    def sample_options(self, options: dict[str, Any]) -> dict[str, Any]:
        """The options, checked against the limits *before* anything is generated:
        ValueError naming the option. A sample needs no more points a frame than
        the solver works with (the limits' working_points)."""
        allowed = {"n_frames", "n_points", "rotate", "noise", "seed"}
        unknown = set(options) - allowed
        if unknown:
            raise ValueError(f"unknown option(s) {sorted(unknown)}; use {sorted(allowed)}")
        limits = limits_from(self.settings)
        ranges = {"n_frames": (limits.min_frames, limits.max_frames),
                  "n_points": (limits.min_points, limits.working_points),
                  "seed": (0, 2**32 - 1)}
        for key, value in options.items():
            if key in ranges:
                lo, hi = ranges[key]
                if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                    raise ValueError(f"{key!r} must be an integer between {lo:,} and {hi:,}, "
                                     f"got {value!r}")
            elif key == "noise":
                if isinstance(value, bool) or not isinstance(value, int | float) \
                        or not math.isfinite(value) or not 0 <= value <= 0.5:
                    raise ValueError(f"'noise' must be a number in [0, 0.5], got {value!r}")
            elif key == "rotate" and not isinstance(value, bool):
                raise ValueError(f"'rotate' must be true or false, got {value!r}")
        return dict(options)

    def make_sample(self, name: str, options: dict[str, Any]
                    ) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
        """The frames of a sample and its ground truth {vertices (T, V, 3), faces (F, 3)}."""
        from solver.samples import make_sample

        sample = make_sample(name, **self.sample_options(options))
        return sample.frames, {"vertices": sample.gt_vertices, "faces": sample.faces}

    # ------------------------------------------------------------------ info
    def queue_length(self) -> int | None:
        """Jobs in status queued, counted in the database (the record of truth; the
        broker's count misses messages a worker has taken and keeps those of jobs
        canceled while queued). None when the database does not answer."""
        try:
            with self.db.session() as s:
                return queries.queued_count(s)
        except SQLAlchemyError:
            return None

    def worker_names(self) -> list[str]:
        if self.embedded_worker is not None:
            return [self.embedded_worker.hostname]
        return self.queue.workers()

    def device_report(self) -> str:
        """The solver device setting, and the GPUs NVML sees on this machine (if any)."""
        gpus = _nvml_gpus()
        return f"{self.settings.device} (GPUs here: {', '.join(gpus) if gpus else 'none'})"


def _nvml_gpus() -> list[str]:
    """GPU names through NVML (nvidia-ml-py, the `gpu` extra); empty without it."""
    try:
        import pynvml
    except ImportError:
        return []
    try:
        pynvml.nvmlInit()
        try:
            count = pynvml.nvmlDeviceGetCount()
            return [str(pynvml.nvmlDeviceGetName(pynvml.nvmlDeviceGetHandleByIndex(i)))
                    for i in range(count)]
        finally:
            pynvml.nvmlShutdown()
    except Exception:
        return []


async def get_state(request: Request) -> ServiceState:
    """The ServiceState of the app handling the request (a FastAPI dependency; async,
    so that it costs no hop to the thread pool)."""
    return request.app.state.tcsr
