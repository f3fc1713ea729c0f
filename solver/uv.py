"""UV points of the shared 2D domain: "as regular as possible" samples.

numpy only. The scoring sample of docs/evaluation.md uses the same regular points
for every patch and every frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def regular_uv_points(m: int, rng: np.random.Generator, rounds: int = 250) -> np.ndarray:
    """m points in [0, 1]^2 spread "as regularly as possible" (docs/evaluation.md).

    Start from m uniform random points; for `rounds` rounds, every point tries a
    step of length `step` in a random direction (clipped to the square) and keeps
    it only where the distance to its nearest neighbour grows; `step` starts at
    1 / (4 sqrt(m)) and is multiplied by 0.994 after each round. All points move
    at once within a round (their neighbours' positions from the round's start).

    Returns (m, 2) float64.
    """
    if m < 1:
        raise ValueError(f"need at least one UV point, got m={m}")
    points = rng.uniform(0.0, 1.0, size=(m, 2))
    if m == 1:
        return points
    step = 1.0 / (4.0 * np.sqrt(m))
    for _ in range(rounds):
        tree = cKDTree(points)
        current, _ = tree.query(points, k=2)
        current = current[:, 1]
        angle = rng.uniform(0.0, 2.0 * np.pi, size=m)
        proposal = points + step * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        np.clip(proposal, 0.0, 1.0, out=proposal)
        # Nearest neighbour of each proposal among the other points: the two
        # nearest of the current set, skipping the point's own old position.
        dist, idx = tree.query(proposal, k=2)
        own = idx[:, 0] == np.arange(m)
        new = np.where(own, dist[:, 1], dist[:, 0])
        better = new > current
        points[better] = proposal[better]
        step *= 0.994
    return points


def scoring_uv(
    n_patches: int, patch_ok: np.ndarray, total: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The scoring sample: `total` UV points spread over the non-collapsed patches.

    Each kept patch gets the same regular points (the first ones of one regular
    set of ceil(total / kept) points; the patches after the first `total % kept`
    get one point fewer), so the total is exactly `total`.

    Args:
        n_patches: P.
        patch_ok: (P,) bool, False for collapsed patches.
        total: M, points in all.
    Returns:
        uv (M, 2) float32 and patch (M,) int16.
    """
    patch_ok = np.asarray(patch_ok, dtype=bool)
    if patch_ok.shape != (n_patches,):
        raise ValueError(f"patch_ok must have shape ({n_patches},), got {patch_ok.shape}")
    kept = np.flatnonzero(patch_ok)
    if kept.size == 0:
        raise ValueError("every patch collapsed: no surface to sample")
    per_patch, extra = divmod(total, kept.size)
    base = regular_uv_points(per_patch + (extra > 0), np.random.default_rng(seed))
    uv_parts, patch_parts = [], []
    for rank, p in enumerate(kept):
        count = per_patch + (rank < extra)
        uv_parts.append(base[:count])
        patch_parts.append(np.full(count, p, dtype=np.int16))
    return np.concatenate(uv_parts).astype(np.float32), np.concatenate(patch_parts)


def grid_uv(resolution: int) -> np.ndarray:
    """The regular grid's coordinates along one axis: (R,) float32 from 0 to 1."""
    return np.linspace(0.0, 1.0, resolution, dtype=np.float32)


def dense_uv(dense: int) -> np.ndarray:
    """(dense^2, 2) float32: every node of the dense x dense grid of the unit
    square, u major (the candidates of a projection onto a patch)."""
    u, v = np.meshgrid(grid_uv(dense), grid_uv(dense), indexing="ij")
    return np.stack([u, v], axis=-1).reshape(-1, 2)
