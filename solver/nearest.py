"""Nearest input points of a frame's whole cloud, for the Chamfer term from the
atlas to the input.

Chamfer between a few hundred atlas samples and a few hundred input samples has
a noise floor of the order of the sampling spacing squared: the atlas->input
term then pulls atlas points towards whichever sparse samples happen to be
drawn, not onto the surface. Looking the nearest point up in the frame's whole
cloud (10,000 points) removes that noise at the cost of a k-d tree query per
step; the input->atlas term still uses the drawn sample.

scipy's cKDTree on the CPU; on other devices a chunked brute-force search in
torch (cKDTree would need a device round trip per step).
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from scipy.spatial import cKDTree


class FrameNeighbours:
    """Nearest-point lookup in each frame's full input cloud.

    Args:
        clouds: T tensors (N_k, 3), normalised, all on one device (the returned
            points live there too).
    """

    def __init__(self, clouds: list[torch.Tensor]) -> None:
        self.clouds = clouds
        on_cpu = all(c.device.type == "cpu" for c in clouds)
        self.trees = [cKDTree(c.numpy()) for c in clouds] if on_cpu else None

    def nearest_indices(self, points: torch.Tensor, frame_ids: np.ndarray
                        ) -> list[torch.Tensor]:
        """(B, M, 3) points of frames frame_ids (B,) -> B int64 tensors (M,),
        the indices of their nearest input points in each frame's cloud."""
        if points.ndim != 3 or points.shape[0] != len(frame_ids):
            raise ValueError(f"points must be (B, M, 3) with B={len(frame_ids)}, "
                             f"got {tuple(points.shape)}")
        query = points.detach()
        if self.trees is None:
            return [_brute_force_nearest(query[b], self.clouds[int(k)])
                    for b, k in enumerate(frame_ids)]
        queries = [(self.trees[int(k)], query[b].numpy()) for b, k in enumerate(frame_ids)]
        threads = torch.get_num_threads()
        if threads > 1 and len(queries) > 1:
            # cKDTree.query releases the GIL: the frames' lookups run side by side
            # on torch's threads (a pool kept per thread count; its own `workers`
            # option starts threads per call, slower on a few hundred points).
            results = list(_pool(threads).map(_query_indices, queries))
        else:
            results = [_query_indices(item) for item in queries]
        return [torch.from_numpy(idx) for idx in results]

    def nearest(self, points: torch.Tensor, frame_ids: np.ndarray) -> torch.Tensor:
        """(B, M, 3) points of frames frame_ids (B,) -> (B, M, 3) their nearest
        input points (no gradient)."""
        indices = self.nearest_indices(points, frame_ids)
        return torch.stack([self.clouds[int(k)][idx] for k, idx in zip(frame_ids, indices,
                                                                        strict=True)])


def _query_indices(item: tuple[cKDTree, np.ndarray]) -> np.ndarray:
    tree, points = item
    return tree.query(points)[1]


@functools.cache
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix="nearest")


# A forked child (a prefork Celery worker) has none of its parent's pool threads.
os.register_at_fork(after_in_child=_pool.cache_clear)


def cloud_motion(clouds: list[np.ndarray], quantile: float = 0.95,
                 trees: list[cKDTree] | None = None) -> np.ndarray:
    """How far each frame's cloud moves to the next: (T - 1,) the `quantile` of
    the nearest-point distances from frame k to k + 1 and back (normalised
    units). A lower bound on how far the material moves (a slide along the
    surface does not show), so an allowance built on it takes a factor.
    trees: k-d trees of the clouds where the caller has them (FrameNeighbours)."""
    if trees is None:
        trees = [cKDTree(np.asarray(c, dtype=np.float64)) for c in clouds]
    out = np.empty(max(len(clouds) - 1, 0))
    for k in range(len(clouds) - 1):
        there, _ = trees[k + 1].query(clouds[k])
        back, _ = trees[k].query(clouds[k + 1])
        out[k] = np.quantile(np.concatenate([there, back]), quantile)
    return out


def _brute_force_nearest(query: torch.Tensor, cloud: torch.Tensor, chunk: int = 4096
                         ) -> torch.Tensor:
    """(M, 3), (N, 3) -> (M,) index of the cloud point nearest to each query point."""
    parts = [torch.cdist(query[i:i + chunk], cloud).argmin(dim=1)
             for i in range(0, query.shape[0], chunk)]
    return torch.cat(parts)
