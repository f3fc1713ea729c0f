"""Cleaning real captures (numpy, scipy, scikit-learn; no torch).

Each step is optional and off by default; `clean_frames` applies the chosen ones
to every frame in a fixed order (crop box, ground plane, statistical outliers,
largest cluster) and returns notes saying what each removed. Points are (N, 3)
arrays in the user's units; distances given as fractions are relative to the
frame's bounding-box diagonal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class CleaningOptions:
    """Which cleaning steps to run and their parameters (all off by default)."""

    crop_box: tuple[Sequence[float], Sequence[float]] | None = None
    """(min xyz, max xyz): keep only the points inside this box."""
    ground_plane: bool = False
    """Remove the dominant plane (RANSAC) if the rest of the cloud lies on one side of it."""
    plane_threshold: float = 0.01
    """Inlier distance of the ground plane, as a fraction of the bounding-box diagonal."""
    up_axis: str | None = None
    """'x', 'y' or 'z': accept only planes whose normal is within 30 degrees of this axis."""
    outliers: bool = False
    """Statistical outlier removal (the mean distance to the k nearest neighbours)."""
    outlier_neighbors: int = 16
    outlier_std: float = 2.0
    """A point is an outlier when its mean k-NN distance exceeds mean + outlier_std * std."""
    largest_cluster: bool = False
    """Keep only the largest spatially connected cluster (DBSCAN)."""
    cluster_eps: float | None = None
    """DBSCAN radius in the user's units; None: 3 x the median distance to the 8th neighbour."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.crop_box is not None:
            lo, hi = (np.asarray(b, dtype=np.float64) for b in self.crop_box)
            if lo.shape != (3,) or hi.shape != (3,) or not (lo < hi).all():
                raise ValueError(
                    "crop_box must be ((xmin, ymin, zmin), (xmax, ymax, zmax)) "
                    "with min < max on every axis"
                )
        if self.up_axis is not None and self.up_axis not in _AXES:
            raise ValueError(f"up_axis must be one of x, y, z, got {self.up_axis!r}")
        if self.outlier_neighbors < 1 or self.outlier_std <= 0:
            raise ValueError("outlier_neighbors must be >= 1 and outlier_std > 0")
        if not 0 < self.plane_threshold < 1:
            raise ValueError("plane_threshold must be a fraction in (0, 1)")
        if self.cluster_eps is not None and self.cluster_eps <= 0:
            raise ValueError("cluster_eps must be positive")

    @property
    def any(self) -> bool:
        """True when at least one step is switched on."""
        return bool(
            self.crop_box is not None or self.ground_plane or self.outliers or self.largest_cluster
        )


def crop_mask(points: np.ndarray, lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    """(N,) bool: points inside the axis-aligned box [lo, hi]."""
    lo_a, hi_a = np.asarray(lo), np.asarray(hi)
    return np.all((points >= lo_a) & (points <= hi_a), axis=1)


def statistical_outlier_mask(points: np.ndarray, k: int = 16, std_ratio: float = 2.0) -> np.ndarray:
    """(N,) bool, True for inliers: mean distance to the k nearest neighbours not above
    mean + std_ratio * std over the frame (the PCL / Open3D definition)."""
    from scipy.spatial import cKDTree

    k = min(k, len(points) - 1)
    if k < 1:
        return np.ones(len(points), dtype=bool)
    dist, _ = cKDTree(points).query(points, k=k + 1)
    mean_d = dist[:, 1:].mean(axis=1)
    return mean_d <= mean_d.mean() + std_ratio * mean_d.std()


def largest_cluster_mask(
    points: np.ndarray, eps: float | None = None, min_samples: int = 8
) -> np.ndarray:
    """(N,) bool: the points of the largest DBSCAN cluster (noise and other clusters dropped)."""
    from scipy.spatial import cKDTree
    from sklearn.cluster import DBSCAN

    if eps is None:
        k = min(min_samples, len(points) - 1)
        dist, _ = cKDTree(points).query(points, k=k + 1)
        eps = 3.0 * float(np.median(dist[:, -1]))
        if eps <= 0:
            return np.ones(len(points), dtype=bool)
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)
    valid = labels[labels >= 0]
    if valid.size == 0:
        return np.ones(len(points), dtype=bool)
    return labels == np.bincount(valid).argmax()


def ground_plane_mask(
    points: np.ndarray,
    threshold: float = 0.01,
    up_axis: str | None = None,
    rng: np.random.Generator | None = None,
    iterations: int = 300,
    one_side: float = 0.95,
) -> tuple[np.ndarray, bool]:
    """RANSAC ground-plane removal: ((N,) bool to keep, whether a ground plane was found).

    The plane with most inliers (distance <= threshold x bbox diagonal) counts as
    ground only if at least `one_side` of the other points lie on one side of it
    (so a flat part of the object itself is not taken for the floor), and, with
    up_axis, if its normal is within 30 degrees of that axis.
    """
    rng = rng or np.random.default_rng(0)
    n = len(points)
    keep_all = np.ones(n, dtype=bool)
    if n < 3:
        return keep_all, False
    pts = np.asarray(points, dtype=np.float64)
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    tol = threshold * diag
    probe = pts if n <= 20_000 else pts[rng.choice(n, 20_000, replace=False)]
    up = None if up_axis is None else np.eye(3)[_AXES[up_axis]]
    best_count, best = 0, None
    for _ in range(iterations):
        a, b, c = probe[rng.choice(len(probe), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-12:
            continue
        normal /= norm
        if up is not None and abs(float(normal @ up)) < np.cos(np.radians(30)):
            continue
        count = int((np.abs((probe - a) @ normal) <= tol).sum())
        if count > best_count:
            best_count, best = count, (a, normal)
    if best is None:
        return keep_all, False
    a, normal = best
    signed = (pts - a) @ normal
    inlier = np.abs(signed) <= tol
    rest = signed[~inlier]
    if rest.size == 0 or max((rest > 0).mean(), (rest < 0).mean()) < one_side:
        return keep_all, False
    return ~inlier, True


def clean_frames(
    frames: Sequence[np.ndarray],
    options: CleaningOptions,
    names: Sequence[str] | None = None,
) -> tuple[list[np.ndarray], list[str]]:
    """Apply the chosen cleaning steps to every frame (N_k, 3); returns (frames, notes).

    The notes say, per step, how many points it removed in total and the most
    from one frame. Frames are never dropped; a frame emptied by cleaning is left
    for validation to report.
    """
    out = [np.asarray(f) for f in frames]
    notes: list[str] = []
    if not options.any:
        return out, notes
    rng = np.random.default_rng(options.seed)

    def step(label: str, fn) -> None:  # fn(points) -> keep mask
        removed = []
        for k, pts in enumerate(out):
            keep = fn(pts) if len(pts) else np.ones(0, dtype=bool)
            removed.append(int((~keep).sum()))
            out[k] = pts[keep]
        worst = int(np.argmax(removed))
        where = f"frame {worst}" + (f" ({names[worst]})" if names and worst < len(names) else "")
        notes.append(
            f"{label}: removed {sum(removed)} points in total (most from {where}: {removed[worst]})"
        )

    if options.crop_box is not None:
        lo, hi = options.crop_box
        step(f"crop box {tuple(lo)}..{tuple(hi)}", lambda p: crop_mask(p, lo, hi))
    if options.ground_plane:
        found = []

        def plane(p: np.ndarray) -> np.ndarray:
            keep, ok = ground_plane_mask(p, options.plane_threshold, options.up_axis, rng)
            found.append(ok)
            return keep

        step("ground plane removal (RANSAC)", plane)
        notes[-1] += f"; a ground plane was found in {sum(found)} of {len(found)} frames"
    if options.outliers:
        step(
            f"statistical outlier removal (k={options.outlier_neighbors}, "
            f"std ratio {options.outlier_std})",
            lambda p: statistical_outlier_mask(p, options.outlier_neighbors, options.outlier_std),
        )
    if options.largest_cluster:
        step("largest cluster (DBSCAN)", lambda p: largest_cluster_mask(p, options.cluster_eps))
    return out, notes
