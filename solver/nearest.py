"""Nearest input points of a frame's whole cloud, for the Chamfer term from the
atlas to the input.

Chamfer between a few hundred atlas samples and a few hundred input samples has
a noise floor of the order of the sampling spacing squared: the atlas->input
term then pulls atlas points towards whichever sparse samples happen to be
drawn, not onto the surface. Looking the nearest point up in the frame's whole
cloud (10,000 points) removes that noise at the cost of a k-d tree query per
step; the input->atlas term still uses the drawn sample.

pykdtree on the CPU: the same nearest points as scipy's cKDTree in about half
its time on a step's few hundred query points a frame (float32 trees). A step
of the fast preset is 0.8-0.9 as costly, a walking_cat run 0.81 as long.
On other devices a chunked brute-force search in torch (a k-d tree would need
a device round trip per step).
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from pykdtree.kdtree import KDTree
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits


class FrameNeighbours:
    """Nearest-point lookup in each frame's full input cloud.

    Args:
        clouds: T tensors (N_k, 3), normalised, all on one device (the returned
            points live there too).
    """

    def __init__(self, clouds: list[torch.Tensor]) -> None:
        self.clouds = clouds
        on_cpu = all(c.device.type == "cpu" for c in clouds)
        self.trees = ([KDTree(np.ascontiguousarray(c.numpy())) for c in clouds]
                      if on_cpu else None)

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
        # pykdtree wants C-ordered queries of its tree's dtype.
        queries = [(self.trees[int(k)],
                    query[b].to(self.clouds[int(k)].dtype).contiguous().numpy())
                   for b, k in enumerate(frame_ids)]
        # The queries release the GIL: the frames' lookups run side by side on
        # as many pool threads as torch has (the pool kept per thread count),
        # each query on one thread (see _pool); even with one thread, the pool
        # keeps pykdtree's OpenMP from starting threads of its own.
        results = _pool(torch.get_num_threads()).map(_query_indices, queries)
        return [torch.from_numpy(idx) for idx in results]

    def nearest(self, points: torch.Tensor, frame_ids: np.ndarray) -> torch.Tensor:
        """(B, M, 3) points of frames frame_ids (B,) -> (B, M, 3) their nearest
        input points (no gradient)."""
        indices = self.nearest_indices(points, frame_ids)
        return torch.stack([self.clouds[int(k)][idx] for k, idx in zip(frame_ids, indices,
                                                                        strict=True)])


def _query_indices(item: tuple[KDTree, np.ndarray]) -> np.ndarray:
    tree, points = item
    return tree.query(points)[1].astype(np.int64)  # pykdtree's indices are uint32


@functools.cache
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix="nearest",
                              initializer=_one_openmp_thread)


def _one_openmp_thread() -> None:
    """A pool thread's OpenMP regions (pykdtree's query loop) run on that
    thread alone: the pool is the parallelism, and a team per query would put
    twice torch's threads on the cores. Only the calling thread's setting
    changes (torch's own threads keep theirs)."""
    threadpool_limits(1, user_api="openmp")


# A forked child (a prefork Celery worker) has none of its parent's pool threads.
os.register_at_fork(after_in_child=_pool.cache_clear)


def cloud_motion(clouds: list[np.ndarray], quantile: float = 0.95) -> np.ndarray:
    """How far each frame's cloud moves to the next: (T - 1,) the `quantile` of
    the nearest-point distances from frame k to k + 1 and back (normalised
    units). A lower bound on how far the material moves (a slide along the
    surface does not show), so an allowance built on it takes a factor."""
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
