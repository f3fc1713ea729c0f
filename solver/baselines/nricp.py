"""Non-rigid ICP between point clouds (the nrICP baseline of the paper's tables).

Frame A's points are first aligned rigidly to frame B (`trimesh.registration.icp`,
no scale, no reflection), then deformed onto B by optimal-step non-rigid ICP
(Amberg et al., CVPR 2007; `trimesh.registration.nricp_amberg`). nricp_amberg
needs a mesh on the source side: a k-nearest-neighbour graph of A's points serves
(`KnnGraph`: its edges carry the stiffness term; normals are not used).

Correspondence strategies (the paper compares them):
- ``direct``: register A onto B for every pair asked for (the best, the slowest);
- ``propagate-nn``: register each frame onto the next, map each point to the
  nearest point of the next frame after deforming, and chain the maps from A to B;
- ``propagate-hungarian``: as propagate-nn, but each step's map is a bijection
  (`scipy.optimize.linear_sum_assignment` on squared distances);
- ``propagate-deform``: carry A's points through the chain of deformations
  (displacements interpolated from the nearest registered points), no snapping.

Units: whatever the clouds are in; the default thresholds assume the
normalisation of docs/evaluation.md (largest bounding-box side of frame 0 is 1).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from solver.config import NRICP_STRATEGIES as STRATEGIES

# (smoothness ws, landmark wl, normal wn, iterations) per stage, stiff to loose.
DEFAULT_STEPS: tuple[tuple[float, float, float, int], ...] = (
    (10.0, 0.0, 0.0, 8),
    (3.0, 0.0, 0.0, 8),
    (1.0, 0.0, 0.0, 8),
    (0.3, 0.0, 0.0, 8),
)


@dataclass
class NricpParams:
    """Settings of one registration. source_points: points of A deformed
    (subsampled); k: neighbours of the source graph; distance_threshold:
    matches farther than this (normalised units) are ignored."""

    strategy: str = "direct"
    source_points: int = 2000
    k: int = 8
    rigid_iterations: int = 30
    steps: tuple[tuple[float, float, float, int], ...] = DEFAULT_STEPS
    distance_threshold: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(
                f"unknown nricp strategy {self.strategy!r}; choose one of {', '.join(STRATEGIES)}"
            )
        if self.source_points < 10:
            raise ValueError(f"nricp source_points must be >= 10, got {self.source_points}")
        if not 3 <= self.k <= 64:
            raise ValueError(f"nricp k must be between 3 and 64, got {self.k}")


class KnnGraph:
    """The source "mesh" nricp_amberg needs, as a k-nearest-neighbour graph.

    nricp_amberg reads only `vertices` (N, 3; it rescales them in place and
    back), `edges` (E, 2; the stiffness term), `vertex_normals` (N, 3; unused
    with normal weight 0), `centroid` (3,) and `scale`. A real Trimesh built
    from a fan of triangles would triple the edges (and the solve time).
    """

    def __init__(self, points: np.ndarray, k: int = 8):
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) <= k:
            raise ValueError(f"need more than k={k} points of shape (N, 3), got {points.shape}")
        _, nbr = cKDTree(points).query(points, k=k + 1)
        pairs = np.stack([np.repeat(np.arange(len(points)), k), nbr[:, 1:].ravel()], axis=1)
        self.edges = np.unique(np.sort(pairs, axis=1), axis=0)  # each undirected edge once
        self.vertices = points.copy()
        self.vertex_normals = np.zeros_like(points)
        self.centroid = points.mean(axis=0)
        self.scale = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def rigid_icp(source: np.ndarray, target: np.ndarray, iterations: int = 30) -> np.ndarray:
    """(4, 4) rigid transform (no scale, no reflection) moving source (N, 3) onto
    target (M, 3), started from the centroid alignment."""
    initial = np.eye(4)
    initial[:3, 3] = target.mean(axis=0) - source.mean(axis=0)
    matrix, _, _ = trimesh.registration.icp(
        source, target, initial=initial, max_iterations=iterations, reflection=False, scale=False
    )
    return matrix


def register(source: np.ndarray, target: np.ndarray, params: NricpParams) -> np.ndarray:
    """Deform source (N, 3) onto target (M, 3): rigid ICP then nrICP. Returns (N, 3)."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    matrix = rigid_icp(source, target, params.rigid_iterations)
    moved = trimesh.transform_points(source, matrix)
    graph = KnnGraph(moved, params.k)
    steps = [list(s) for s in params.steps]
    out = trimesh.registration.nricp_amberg(
        graph, target, steps=steps, distance_threshold=params.distance_threshold,
        use_faces=False, use_vertex_normals=False,
    )
    return np.asarray(out, dtype=np.float64)


class NricpMatcher:
    """Pair-wise correspondences over one sequence, registrations cached.

    clouds: T arrays (N_k, 3). Each frame is subsampled once to
    params.source_points points (`self.points[k]`), which are what gets deformed.
    """

    def __init__(self, clouds: list[np.ndarray], params: NricpParams):
        if len(clouds) < 2:
            raise ValueError("nricp needs at least 2 frames")
        self.params = params
        rng = np.random.default_rng(params.seed)
        self.points: list[np.ndarray] = []
        for cloud in clouds:
            cloud = np.asarray(cloud, dtype=np.float64)
            if len(cloud) > params.source_points:
                cloud = cloud[np.sort(rng.choice(len(cloud), params.source_points, replace=False))]
            self.points.append(cloud)
        self.trees = [cKDTree(p) for p in self.points]
        self._deformed: dict[tuple[int, int], np.ndarray] = {}
        self._step_map: dict[tuple[int, int], np.ndarray] = {}
        self.registrations = 0

    def deformed(self, a: int, b: int) -> np.ndarray:
        """self.points[a] (N_a, 3) deformed onto frame b (cached)."""
        key = (a, b)
        if key not in self._deformed:
            self._deformed[key] = register(self.points[a], self.points[b], self.params)
            self.registrations += 1
        return self._deformed[key]

    def step_map(self, a: int, b: int) -> np.ndarray:
        """(N_a,) index into self.points[b] for each point of a (nn or Hungarian)."""
        key = (a, b)
        if key not in self._step_map:
            moved = self.deformed(a, b)
            if self.params.strategy == "propagate-hungarian":
                cost = ((moved[:, None, :] - self.points[b][None, :, :]) ** 2).sum(axis=2)
                rows, cols = linear_sum_assignment(cost)
                index = np.full(len(moved), -1, dtype=np.int64)
                index[rows] = cols
                unmatched = index < 0  # more points in a than in b
                if unmatched.any():
                    index[unmatched] = self.trees[b].query(moved[unmatched])[1]
            else:
                index = self.trees[b].query(moved)[1]
            self._step_map[key] = np.asarray(index, dtype=np.int64)
        return self._step_map[key]

    def _carry(self, a: int, b: int, positions: np.ndarray, neighbours: int = 4) -> np.ndarray:
        """Move positions (Q, 3) in frame a by the deformation a -> b,
        interpolated (inverse distance) from the nearest registered points."""
        dist, idx = self.trees[a].query(positions, k=neighbours)
        weight = 1.0 / np.maximum(dist, 1e-9)
        weight /= weight.sum(axis=1, keepdims=True)
        shift = self.deformed(a, b) - self.points[a]
        return positions + (weight[:, :, None] * shift[idx]).sum(axis=1)

    def match(self, a: int, b: int, points_a: np.ndarray) -> np.ndarray:
        """Where points_a (Q, 3) of frame a land in frame b: (Q, 3)."""
        points_a = np.asarray(points_a, dtype=np.float64)
        if a == b:
            return points_a.copy()
        strategy = self.params.strategy
        if strategy == "direct":
            j = self.trees[a].query(points_a)[1]
            return self.deformed(a, b)[j]
        step = 1 if b > a else -1
        chain = list(range(a, b + step, step))
        if strategy == "propagate-deform":
            positions = points_a
            for k, nxt in itertools.pairwise(chain):
                positions = self._carry(k, nxt, positions)
            return positions
        index = self.trees[a].query(points_a)[1]
        for k, nxt in itertools.pairwise(chain):
            index = self.step_map(k, nxt)[index]
        return self.points[b][index]
