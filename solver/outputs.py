"""The one output layer: progress records, atomic files, the report, GLB export,
scoring and the correspondence codec, shared by the CLI and the worker.

numpy only (no torch), so that the service may decode what the worker encoded.
The output folder's layout is documented in docs/CONTRACTS.md.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import solver
from solver.contracts import ANIMATION_GLB, frame_glb_name
from solver.files import atomic_write

if TYPE_CHECKING:
    from solver.config import SolverConfig
    from solver.evaluation import Scores

UV_SCALE = 65535.0  # a map's (u, v) are stored as round(u x UV_SCALE) in uint16


@dataclass
class Progress:
    """What a run reports as it goes: stage, step i of total, the fraction of
    the whole run done (0..1), the latest losses, seconds so far and left."""

    stage: str
    iteration: int
    total: int
    fraction: float
    losses: dict[str, float] = field(default_factory=dict)
    elapsed_s: float = 0.0
    eta_s: float | None = None


def save_npz(path: Path, **arrays: np.ndarray) -> None:
    """np.savez_compressed to `path` atomically (a temporary file, then a rename)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    atomic_write(path, write)


def write_report(outdir: Path, report: dict[str, Any]) -> None:
    """outdir/report.json, atomically."""
    atomic_write(outdir / "report.json", lambda tmp: tmp.write_text(json.dumps(report, indent=1)))


def subsample(frames: list[np.ndarray], max_points: int, rng: np.random.Generator
              ) -> tuple[list[np.ndarray], list[str]]:
    """At most max_points rows of each (N_k, 3) frame (a uniform draw by rng,
    order kept), as float32, and a note per subsampled frame."""
    kept, notes = [], []
    for k, frame in enumerate(frames):
        if len(frame) > max_points:
            frame = frame[np.sort(rng.choice(len(frame), max_points, replace=False))]
            notes.append(f"frame {k}: subsampled to {max_points} points")
        kept.append(np.ascontiguousarray(frame, dtype=np.float32))
    return kept, notes


def run_facts(config: SolverConfig, device: str, threads: int | None, frames: list[np.ndarray],
              started: float) -> dict[str, Any]:
    """The report's fields that every method writes (started: time.monotonic())."""
    return {
        "tcsr_version": solver.__version__,
        "method": config.method,
        "preset": config.preset,
        "config": config.to_dict(),
        "seed": config.seed,
        "device": device,
        "threads": threads,
        "host": platform.node(),
        "frames": len(frames),
        "points_per_frame": [len(f) for f in frames],
        "wall_s": round(time.monotonic() - started, 3),
    }


def glb_assets(outdir: Path) -> Iterator[tuple[str, bytes]]:
    """The GLBs of a run with a surface, from outdir/surface.npz: each frame's
    (asset name, bytes), then animation.glb. One at a time, so that a caller may
    stop between them."""
    from solver.gltf import animation_glb, frame_glb

    with np.load(outdir / "surface.npz") as s:
        grid, uv_axis, patch_ok = s["grid"], s["uv_axis"], s["patch_ok"]
    for k in range(len(grid)):
        yield frame_glb_name(k), frame_glb(grid[k], uv_axis, patch_ok)
    yield ANIMATION_GLB, animation_glb(grid, uv_axis, patch_ok)


def write_glbs(outdir: Path) -> None:
    """animation.glb and frames/{k}.glb into outdir."""
    for name, data in glb_assets(outdir):
        path = outdir / name
        path.parent.mkdir(exist_ok=True)
        atomic_write(path, lambda tmp, data=data: tmp.write_bytes(data))


def score(outdir: Path, gt_vertices: np.ndarray, *, n_pairs: int = 500,
          seed: int = 0) -> Scores:
    """The docs/evaluation.md metrics (docs/evaluation.md) of outdir/reconstruction.npz
    against ground-truth vertices (T, V, 3), both normalised by the ground
    truth's first frame. Without a surface (tracked points: nricp, cc) CD is
    left out: it is not defined there. Raises ValueError on a frame-count mismatch."""
    from solver.evaluation import evaluate_atlas, normalisation

    with np.load(outdir / "reconstruction.npz") as rec:
        points = rec["points"].astype(np.float64)
        surface = "uv" in rec.files and "patch" in rec.files
    gt = np.asarray(gt_vertices, dtype=np.float64)
    if len(gt) != len(points):
        raise ValueError(f"{len(points)} reconstructed frames but {len(gt)} ground-truth frames")
    centre, scale = normalisation(gt[0])
    return evaluate_atlas((points - centre) / scale, (gt - centre) / scale, n_pairs=n_pairs,
                          seed=seed, surface=surface)


def encode_map(patch: np.ndarray, uv: np.ndarray) -> tuple[bytes, bytes]:
    """One frame's correspondence map, (S,) patch indices and (S, 2) uv in
    [0, 1], as little-endian int16 and uint16 bytes (resolution 1.5e-5)."""
    q = np.round(np.clip(uv, 0.0, 1.0) * UV_SCALE).astype("<u2")
    return patch.astype("<i2").tobytes(), q.tobytes()


def decode_map(patch: bytes, uv: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `encode_map`: (S,) int16 patches and (S, 2) float32 uv."""
    return (np.frombuffer(patch, dtype="<i2"),
            np.frombuffer(uv, dtype="<u2").reshape(-1, 2).astype(np.float32) / UV_SCALE)
