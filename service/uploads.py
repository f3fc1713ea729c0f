"""Turning an upload into a validated sequence, with the service's limits.

Files are written into a scratch folder of the artifact store (streamed, with
a byte budget) and read with the solver's numpy-only input module, in a
memory-limited child process (service.parsing runs load_frames and
load_ground_truth); nothing of the upload survives a rejection.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
from fastapi import UploadFile

from service.settings import Settings
from solver.sequence import (
    LoadedSequence,
    SequenceError,
    SequenceLimits,
    load_sequence_from_files,
)
from solver.sequence.archive import checked_members

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


class UploadTooLarge(Exception):
    """The upload exceeds the byte limit (HTTP 413)."""


def limits_from(settings: Settings) -> SequenceLimits:
    """The sequence limits the service enforces."""
    return SequenceLimits(max_frames=settings.max_frames, max_points=settings.max_points,
                          max_total_points=settings.max_total_points,
                          max_file_bytes=settings.max_upload_bytes)


def safe_name(name: str | None, k: int) -> str:
    """A file name without folders or odd characters (keeps the extension)."""
    base = Path((name or "").replace("\\", "/")).name
    base = _SAFE.sub("_", base).lstrip(".")
    return base or f"upload_{k}"


async def save_uploads(files: list[UploadFile], folder: Path, budget: int) -> list[Path]:
    """Write uploads into folder (unique safe names); UploadTooLarge past `budget` bytes."""
    paths: list[Path] = []
    used = 0
    seen: set[str] = set()
    for k, upload in enumerate(files):
        name = safe_name(upload.filename, k)
        if name in seen:
            name = f"{k:05d}_{name}"
        seen.add(name)
        path = folder / name
        with open(path, "wb") as fh:
            while chunk := await upload.read(1024 * 1024):
                used += len(chunk)
                if used > budget:
                    raise UploadTooLarge(
                        f"upload larger than the limit of {budget} bytes")
                fh.write(chunk)
        paths.append(path)
    return paths


def load_frames(paths: list[Path], settings: Settings) -> LoadedSequence:
    """The validated sequence in the uploaded files (one archive or per-frame files).

    A mesh-sequence NPZ brings its ground truth (gt_vertices, gt_faces). Raises
    SequenceError naming the file or frame at fault.
    """
    if not paths:
        raise SequenceError("no files uploaded (send the sequence in the 'files' field)")
    return load_sequence_from_files([(p.name, p) for p in paths], limits=limits_from(settings))


def load_ground_truth(path: Path, n_frames: int, settings: Settings) -> dict[str, np.ndarray]:
    """A ground-truth mesh sequence: NPZ with `vertices` (T, V, 3), optional `faces` (F, 3).

    Vertex i of every frame must be the same material point. The archive's
    central directory is checked first (solver.sequence.archive: member names,
    ratios) and its arrays may expand to settings.max_ground_truth_bytes at
    most, so reading it costs memory bounded by that, not by the compression
    ratio. Raises SequenceError.
    """
    where = f"ground truth {path.name}"
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as zf:
            members = checked_members(zf, limits_from(settings), where)
        expanded = sum(info.file_size for _, info in members)
        if expanded > settings.max_ground_truth_bytes:
            raise SequenceError(f"{where}: its arrays expand to {expanded:,} bytes; at most "
                                f"{settings.max_ground_truth_bytes:,} are allowed "
                                f"(TCSR_MAX_GROUND_TRUTH_BYTES)")
    elif path.stat().st_size > settings.max_ground_truth_bytes:
        raise SequenceError(f"{where}: larger than {settings.max_ground_truth_bytes:,} bytes")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "vertices" not in z.files:
                raise SequenceError(f"{where}: no 'vertices' array (T, V, 3); has {z.files}")
            vertices = np.asarray(z["vertices"])
            faces = np.asarray(z["faces"]) if "faces" in z.files else None
    except SequenceError:
        raise
    except Exception as exc:
        raise SequenceError(f"{where}: not a readable NPZ file ({exc})") from exc
    if vertices.ndim != 3 or vertices.shape[2] != 3 or not np.issubdtype(
            vertices.dtype, np.number):
        raise SequenceError(f"{where}: 'vertices' must be numbers of shape (T, V, 3), "
                            f"got {vertices.dtype} {tuple(vertices.shape)}")
    if vertices.shape[0] != n_frames:
        raise SequenceError(f"{where}: {vertices.shape[0]} frames but the input has {n_frames}")
    if not np.isfinite(vertices).all():
        raise SequenceError(f"{where}: non-finite vertex coordinates")
    out = {"vertices": vertices.astype(np.float32)}
    if faces is not None:
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise SequenceError(f"{where}: 'faces' must be integers of shape (F, 3)")
        if faces.size and (faces.min() < 0 or faces.max() >= vertices.shape[1]):
            raise SequenceError(f"{where}: 'faces' index a vertex that does not exist")
        out["faces"] = faces.astype(np.int64)
    return out
