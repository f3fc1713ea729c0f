"""Frame-to-frame correspondences through the shared (patch, u, v) domain.

numpy and scipy only, so the HTTP service answers queries without torch. The
surface of a frame is its `surface.npz` grid: each patch sampled on a regular
R x R grid of the unit square; between grid nodes it is interpolated
bilinearly (the same surface the GLB meshes show, up to the triangulation).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from solver.uv import dense_uv


@dataclass
class CorrespondenceMaps:
    """Per-frame maps: each input point's (patch, u, v) on its own frame's surface.

    offsets (T+1,) int64; patch (S,) int16; uv (S, 2) float32; rows
    offsets[k]:offsets[k+1] belong to frame k.
    """

    offsets: np.ndarray
    patch: np.ndarray
    uv: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.offsets) - 1

    def frame(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(patch (N_k,), uv (N_k, 2)) of frame k."""
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} out of range 0..{self.n_frames - 1}")
        lo, hi = self.offsets[k], self.offsets[k + 1]
        return self.patch[lo:hi], self.uv[lo:hi]

    @classmethod
    def from_frames(cls, maps: list[tuple[np.ndarray, np.ndarray]]) -> CorrespondenceMaps:
        sizes = [len(p) for p, _ in maps]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        patch = np.concatenate([p for p, _ in maps]).astype(np.int16)
        uv = np.concatenate([u for _, u in maps]).astype(np.float32)
        return cls(offsets=offsets, patch=patch, uv=uv)

    def save(self, path: Path) -> None:
        np.savez_compressed(path, offsets=self.offsets, patch=self.patch, uv=self.uv)

    @classmethod
    def load(cls, path: Path) -> CorrespondenceMaps:
        with np.load(path) as data:
            return cls(offsets=data["offsets"], patch=data["patch"], uv=data["uv"])


def surface_points(grid: np.ndarray, patch: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of one frame's grid at (patch, u, v).

    Args:
        grid: (P, R, R, 3), u along axis 1, v along axis 2, nodes at linspace(0, 1, R).
        patch: (N,) int patch indices.
        uv: (N, 2) in [0, 1]^2.
    Returns:
        (N, 3) float32.
    """
    grid = np.asarray(grid)
    if grid.ndim != 4 or grid.shape[1] != grid.shape[2] or grid.shape[3] != 3:
        raise ValueError(f"grid must be (P, R, R, 3), got {grid.shape}")
    patch = np.asarray(patch, dtype=np.int64)
    uv = np.clip(np.asarray(uv, dtype=np.float64), 0.0, 1.0)
    r = grid.shape[1]
    s = uv * (r - 1)
    i0 = np.minimum(np.floor(s).astype(np.int64), r - 2)
    t = s - i0
    iu, iv = i0[:, 0], i0[:, 1]
    tu, tv = t[:, :1], t[:, 1:]
    c00 = grid[patch, iu, iv]
    c10 = grid[patch, iu + 1, iv]
    c01 = grid[patch, iu, iv + 1]
    c11 = grid[patch, iu + 1, iv + 1]
    out = (1 - tu) * ((1 - tv) * c00 + tv * c01) + tu * ((1 - tv) * c10 + tv * c11)
    return out.astype(np.float32)


def sample_frames(grids: np.ndarray, patch: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(T, N, 3) float32: every frame's grid (T, P, R, R, 3) at the same
    (patch (N,), uv (N, 2)), row n the same material point in every frame."""
    return np.stack([surface_points(g, patch, uv) for g in grids])


def project_to_grid(
    grid: np.ndarray, patch_ok: np.ndarray, points: np.ndarray, dense: int = 40
) -> tuple[np.ndarray, np.ndarray]:
    """Each point's nearest point on one frame's grid surface, as (patch, u, v).

    The kept patches are sampled bilinearly on a dense x dense grid of the unit
    square (about 1/40 of a patch's side apart, as `Reconstruction.project`
    does on the atlas) and each point takes its nearest sample.
    Args:
        grid: (P, R, R, 3) one frame's surface grid.
        patch_ok: (P,) bool, False for collapsed patches (never chosen).
        points: (N, 3), the grid's coordinates.
    Returns:
        patch (N,) int16 and uv (N, 2) float32.
    """
    patch_ok = np.asarray(patch_ok, dtype=bool)
    kept = np.flatnonzero(patch_ok)
    if kept.size == 0:
        raise ValueError("every patch collapsed: no surface to project onto")
    base = dense_uv(dense)
    patches = np.repeat(kept, len(base))
    candidates = surface_points(grid, patches, np.tile(base, (kept.size, 1)))
    _, idx = cKDTree(candidates).query(np.asarray(points))
    return kept[idx // len(base)].astype(np.int16), base[idx % len(base)]


def map_frame(
    maps: CorrespondenceMaps,
    grid: np.ndarray,
    inputs: list[np.ndarray],
    source: int,
    target: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Where each input point of frame `source` goes in frame `target`.

    Args:
        maps: the per-frame correspondence maps.
        grid: (T, P, R, R, 3) surface grids.
        inputs: the T input point clouds (N_k, 3).
    Returns:
        points (N_source, 3): the corresponding points on surface `target`;
        nearest (N_source,) int64: index of the input point of `target` nearest
        to each of them.
    """
    n_frames = grid.shape[0]
    for name, k in (("source", source), ("target", target)):
        if not 0 <= k < n_frames:
            raise IndexError(f"{name} frame {k} out of range 0..{n_frames - 1}")
    patch, uv = maps.frame(source)
    points = surface_points(grid[target], patch, uv)
    _, nearest = cKDTree(inputs[target]).query(points)
    return points, nearest.astype(np.int64)
