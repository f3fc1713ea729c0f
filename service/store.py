"""Artifact store: a directory tree of job inputs, solver runs and assets.

Layout under the root:
    jobs/{id}/input/sequence.npz       frames as `points_k` (N_k, 3) float32
    jobs/{id}/input/ground_truth.npz   optional, `vertices` (T, V, 3), `faces` (F, 3)
    jobs/{id}/run/                     the solver's output folder (docs/CONTRACTS.md)
    jobs/{id}/assets/                  what the API serves (GLBs, NPZ copies)
    tmp/                               partial writes and uploads being validated

Every write goes to a temporary file in the same file system, is fsynced and then
renamed into place, so a crash never leaves a half-written file under its name;
the rename runs inside the caller's write guard (solver.files), which is how a
worker whose lease on the job was taken over is kept from writing.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from solver.files import replace

_ID = re.compile(r"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$")
_NAME = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")


class ArtifactStore:
    """Files of every job under one root directory (shared by API and workers)."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root).resolve()
        (self.root / "jobs").mkdir(parents=True, exist_ok=True)
        (self.root / "tmp").mkdir(parents=True, exist_ok=True)

    def job_dir(self, job_id: str) -> Path:
        """The folder of one job; raises ValueError for anything but a UUID."""
        if not _ID.match(job_id):
            raise ValueError(f"not a job id: {job_id!r}")
        return self.root / "jobs" / job_id

    def path(self, job_id: str, name: str) -> Path:
        """Path of `name` (e.g. 'assets/animation.glb') inside a job's folder."""
        if not _NAME.match(name) or ".." in name.split("/"):
            raise ValueError(f"not an artifact name: {name!r}")
        return self.job_dir(job_id) / name

    def exists(self, job_id: str, name: str) -> bool:
        """Whether the artifact is present (complete, thanks to atomic writes)."""
        return self.path(job_id, name).is_file()

    def write_bytes(self, job_id: str, name: str, data: bytes) -> Path:
        """Atomically write `data` as the artifact `name`."""
        with self.open_atomic(job_id, name) as fh:
            fh.write(data)
        return self.path(job_id, name)

    def write_npz(self, job_id: str, name: str, **arrays: np.ndarray) -> Path:
        """Atomically write arrays as an uncompressed NPZ."""
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return self.write_bytes(job_id, name, buf.getvalue())

    def copy_in(self, job_id: str, name: str, src: str | os.PathLike) -> Path:
        """Atomically copy a file into the store."""
        with open(src, "rb") as fin, self.open_atomic(job_id, name) as fout:
            shutil.copyfileobj(fin, fout, 1024 * 1024)
        return self.path(job_id, name)

    @contextmanager
    def open_atomic(self, job_id: str, name: str) -> Iterator[io.BufferedWriter]:
        """A binary file handle whose content appears under `name` only on success."""
        final = self.path(job_id, name)
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".part-", dir=final.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            replace(tmp, final)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @contextmanager
    def scratch(self) -> Iterator[Path]:
        """A temporary folder inside the store, removed on exit."""
        path = self.root / "tmp" / uuid.uuid4().hex
        path.mkdir(parents=True)
        try:
            yield path
        finally:
            shutil.rmtree(path, ignore_errors=True)

    def delete_job(self, job_id: str) -> None:
        """Remove every file of a job."""
        shutil.rmtree(self.job_dir(job_id), ignore_errors=True)

    def remove(self, job_id: str, name: str) -> None:
        """Remove one artifact file or folder of a job (no error if absent)."""
        p = self.path(job_id, name)
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)

    def load_frames(self, job_id: str) -> list[np.ndarray]:
        """The job's input sequence: T float32 arrays (N_k, 3)."""
        with np.load(self.path(job_id, "input/sequence.npz")) as z:
            n = len([k for k in z.files if k.startswith("points_")])
            return [np.asarray(z[f"points_{k}"], dtype=np.float32) for k in range(n)]

    def save_frames(self, job_id: str, frames: list[np.ndarray]) -> Path:
        """Store an input sequence as input/sequence.npz (`points_k` arrays)."""
        return self.write_npz(job_id, "input/sequence.npz",
                              **{f"points_{k}": f for k, f in enumerate(frames)})
