"""Strict validation of an in-memory point-cloud sequence (numpy only).

A sequence is a list of T float32 arrays of shape (N_k, 3) (docs/CONTRACTS.md).
`validate_frames` checks it against `SequenceLimits` and raises `SequenceError`
with a message that names the frame (and its file, where known) and the problem.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


class SequenceError(ValueError):
    """Bad sequence input; the message names the file or frame and the problem."""


@dataclass
class SequenceLimits:
    """Bounds a sequence must respect; the service sets them from its settings.

    Point counts are per frame, except `max_total_points` (over all frames, before
    subsampling: the loaders stop reading at the frame that passes it). Frames
    with more than `working_points` points are subsampled (uniformly at random,
    reported in the notes) by the loaders, not rejected; frames above
    `max_points` are rejected.
    """

    min_frames: int = 2
    max_frames: int = 1000
    min_points: int = 100
    max_points: int = 1_000_000
    max_total_points: int = 50_000_000
    working_points: int = 10_000
    allow_mixed_sizes: bool = True
    zip_max_members: int = 2000
    zip_max_uncompressed_bytes: int = 2 * 1024**3
    zip_max_ratio: float = 200.0
    max_file_bytes: int = 512 * 1024**2

    def __post_init__(self) -> None:
        for name in (
            "min_frames",
            "max_frames",
            "min_points",
            "max_points",
            "max_total_points",
            "working_points",
            "zip_max_members",
            "zip_max_uncompressed_bytes",
            "max_file_bytes",
        ):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
                raise ValueError(f"SequenceLimits.{name} must be a positive integer, got {value!r}")
        if self.min_frames > self.max_frames:
            raise ValueError("SequenceLimits.min_frames is larger than max_frames")
        if self.min_points > self.max_points:
            raise ValueError("SequenceLimits.min_points is larger than max_points")
        if self.zip_max_ratio <= 1:
            raise ValueError("SequenceLimits.zip_max_ratio must be > 1")


def frame_label(k: int, names: Sequence[str] | None, source: str) -> str:
    """Human-readable name of frame k for error messages, e.g. "frame 3 (scan_003.ply)"."""
    if names is not None and k < len(names) and names[k]:
        return f"{source}: frame {k} ({names[k]})"
    return f"{source}: frame {k}"


def validate_frame(
    points: object,
    k: int,
    limits: SequenceLimits,
    source: str = "input",
    names: Sequence[str] | None = None,
) -> np.ndarray:
    """Check one frame and return it as a C-contiguous float32 (N, 3) array."""
    where = frame_label(k, names, source)
    if points is None:
        raise SequenceError(f"{where}: no points (got None)")
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError) as exc:  # ragged nested lists and the like
        raise SequenceError(f"{where}: not an array of points ({exc})") from exc
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise SequenceError(f"{where}: points must be numbers, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.complexfloating) or arr.dtype == bool:
        raise SequenceError(f"{where}: points must be real numbers, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SequenceError(
            f"{where}: expected an array of shape (N, 3), got shape {tuple(arr.shape)}"
        )
    n = arr.shape[0]
    if n == 0:
        raise SequenceError(f"{where}: empty frame (0 points)")
    if n < limits.min_points:
        raise SequenceError(
            f"{where}: too few points ({n}; at least {limits.min_points} are needed)"
        )
    if n > limits.max_points:
        raise SequenceError(
            f"{where}: too many points ({n}; at most {limits.max_points} are allowed)"
        )
    if np.issubdtype(arr.dtype, np.floating):
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            kinds = []
            if np.isnan(arr).any():
                kinds.append("NaN")
            if np.isinf(arr).any():
                kinds.append("infinite")
            raise SequenceError(
                f"{where}: {int(bad.sum())} point(s) with {' and '.join(kinds)} coordinates "
                f"(first at row {int(np.argmax(bad))})"
            )
    with np.errstate(over="ignore"):
        out = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.isfinite(out).all():
        raise SequenceError(f"{where}: coordinates too large for float32 (overflow to infinity)")
    extent = out.max(axis=0) - out.min(axis=0)
    if float(extent.max()) == 0.0:
        raise SequenceError(f"{where}: all {n} points are identical (zero extent)")
    return out


def check_total_points(total: int, k: int, limits: SequenceLimits, source: str,
                       names: Sequence[str] | None = None) -> None:
    """SequenceError when `total` points (frames 0..k) exceed limits.max_total_points."""
    if total > limits.max_total_points:
        raise SequenceError(
            f"{frame_label(k, names, source)}: the frames up to this one hold {total:,} points; "
            f"at most {limits.max_total_points:,} are allowed over the whole sequence"
        )


def validate_frames(
    frames: Sequence[object] | np.ndarray,
    limits: SequenceLimits | None = None,
    source: str = "input",
    names: Sequence[str] | None = None,
) -> list[np.ndarray]:
    """Validate a sequence and return it as a list of float32 (N_k, 3) arrays.

    `frames` is a list of (N_k, 3) arrays or one (T, N, 3) array. `source` (a file
    or upload name) and `names` (one per frame) appear in error messages.
    Raises SequenceError for: too few or too many frames, a frame of the wrong
    shape or dtype, an empty frame, fewer than `min_points` or more than
    `max_points` points, NaN or infinite values, all points identical, and mixed
    frame sizes when `allow_mixed_sizes` is False.
    """
    limits = limits or SequenceLimits()
    if isinstance(frames, np.ndarray):
        if frames.dtype != object and frames.ndim != 3:
            raise SequenceError(
                f"{source}: a sequence array must have shape (T, N, 3), got {tuple(frames.shape)}"
            )
        frames = list(frames)
    elif isinstance(frames, str | bytes | dict) or not isinstance(frames, Sequence):
        raise SequenceError(f"{source}: expected a list of frames, got {type(frames).__name__}")
    t = len(frames)
    if t < limits.min_frames:
        raise SequenceError(
            f"{source}: too few frames ({t}; at least {limits.min_frames} are needed)"
        )
    if t > limits.max_frames:
        raise SequenceError(
            f"{source}: too many frames ({t}; at most {limits.max_frames} are allowed)"
        )
    out = [validate_frame(f, k, limits, source, names) for k, f in enumerate(frames)]
    check_total_points(sum(len(f) for f in out), len(out) - 1, limits, source, names)
    if not limits.allow_mixed_sizes:
        sizes = [len(f) for f in out]
        if len(set(sizes)) > 1:
            k = next(i for i, s in enumerate(sizes) if s != sizes[0])
            raise SequenceError(
                f"{frame_label(k, names, source)}: has {sizes[k]} points but frame 0 has "
                f"{sizes[0]}; mixed frame sizes are not allowed here"
            )
    return out
