"""A trained atlas: per-frame codes, sampling at shared UV points, projection
of input points onto the surface. Results are in the user's coordinates.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from solver.config import SolverConfig
from solver.losses import determinant, metric_tensor
from solver.model import AtlasModel
from solver.uv import dense_uv, grid_uv, regular_uv_points, scoring_uv

COLLAPSE_RATIO = 1e-3  # docs/evaluation.md: a patch below this share of the mean det g is collapsed


class Reconstruction:
    """The atlas of every frame of a sequence.

    Args:
        model: the trained model.
        frames: T normalised float32 arrays (N_k, 3) (the training input).
        centre, scale: the normalisation (user = normalised * scale + centre).
        config: the run's configuration.
    """

    def __init__(
        self,
        model: AtlasModel,
        frames: list[np.ndarray],
        centre: np.ndarray,
        scale: float,
        config: SolverConfig,
        device: torch.device,
        rotations: np.ndarray | None = None,
        translations: np.ndarray | None = None,
    ) -> None:
        self.model = model.eval()
        self.config = config
        self.device = device
        self.centre = np.asarray(centre, dtype=np.float64)
        self.scale = float(scale)
        self.frames = frames
        t = len(frames)
        # Rigid pre-alignment (solver.align): training frame k = normalised @ R_k^T + t_k.
        self.rotations = np.tile(np.eye(3), (t, 1, 1)) if rotations is None else rotations
        self.translations = np.zeros((t, 3)) if translations is None else translations
        self.codes = self._frame_codes(frames)  # (T, C)

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    @torch.no_grad()
    def _frame_codes(self, frames: list[np.ndarray], draws: int = 8) -> torch.Tensor:
        """(T, C): each frame's code, the mean over `draws` random subsets of
        points_per_frame points (as in training), fixed by the seed."""
        gen = torch.Generator().manual_seed(self.config.seed + 1)
        n = self.config.sampling.points_per_frame
        codes = []
        for k, frame in enumerate(frames):
            cloud = torch.from_numpy(frame)
            if cloud.shape[0] >= n:
                idx = torch.stack([torch.randperm(cloud.shape[0], generator=gen)[:n]
                                   for _ in range(draws)])
            else:
                idx = torch.randint(cloud.shape[0], (draws, n), generator=gen)
            ids = torch.full((draws,), k, dtype=torch.long, device=self.device)
            codes.append(self.model.codes(cloud[idx].to(self.device), ids).mean(dim=0))
        return torch.stack(codes)

    def to_user(self, points: np.ndarray) -> np.ndarray:
        """Training coordinates (T, ..., 3), first axis all frames, to the user's."""
        shape = points.shape
        flat = points.reshape(shape[0], -1, 3) - self.translations[:, None, :]
        flat = np.einsum("tnj,tjk->tnk", flat, self.rotations)  # undo x @ R^T + t
        return (flat * self.scale + self.centre).astype(np.float32).reshape(shape)

    @torch.no_grad()
    def evaluate(
        self, uv: np.ndarray, frames: list[int] | None = None, jacobian: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The atlas at per-patch UV points.

        Args:
            uv: (P, n, 2) UV points of each patch.
            frames: frame indices (default all).
        Returns:
            points (F, P, n, 3) normalised, and det g (F, P, n) when jacobian.
        """
        frames = list(range(self.n_frames)) if frames is None else frames
        uv_t = torch.tensor(np.asarray(uv), dtype=torch.float32, device=self.device)
        points, dets = [], []
        for chunk in np.array_split(np.asarray(frames), max(1, len(frames) // 16)):
            pts, jac = self.model.decoder(uv_t, self.codes[chunk], jacobian=jacobian)
            points.append(pts.cpu().numpy())
            if jacobian:
                dets.append(determinant(metric_tensor(jac)).cpu().numpy())
        return np.concatenate(points), (np.concatenate(dets) if jacobian else None)

    def patch_ok(self, n_uv: int = 400) -> np.ndarray:
        """(P,) bool: False for patches collapsed in any frame (docs/evaluation.md:
        mean det g below COLLAPSE_RATIO times the mean over all patches)."""
        uv = regular_uv_points(n_uv, np.random.default_rng(self.config.seed), rounds=50)
        uv = np.broadcast_to(uv, (self.model.n_patches, n_uv, 2))
        _, det = self.evaluate(uv, jacobian=True)
        mean = det.mean(axis=2)  # (T, P)
        collapsed = mean < COLLAPSE_RATIO * mean.mean(axis=1, keepdims=True)
        return ~collapsed.any(axis=0)

    def scoring_uv(self, patch_ok: np.ndarray, total: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The docs/evaluation.md sample's uv (M, 2) float32 and patch (M,) int16
        (solver.uv.scoring_uv with this run's eval_points and seed)."""
        return scoring_uv(self.model.n_patches, patch_ok, total or self.config.outputs.eval_points,
                          seed=self.config.seed)

    def scoring_sample(
        self, patch_ok: np.ndarray, total: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The docs/evaluation.md sample: points (T, M, 3) user coordinates, uv (M, 2),
        patch (M,) int16; row m is the same atlas point in every frame."""
        total = total or self.config.outputs.eval_points
        uv, patch = self.scoring_uv(patch_ok, total)
        # One evaluation: every patch at the first `width` points of the set,
        # then each row picks its own patch and slot.
        slot = np.zeros(total, dtype=np.int64)
        for p in np.unique(patch):
            rows = np.flatnonzero(patch == p)
            slot[rows] = np.arange(len(rows))
        width = int(slot.max()) + 1
        first = np.flatnonzero(patch == patch[0])
        packed = np.broadcast_to(uv[first[:width]], (self.model.n_patches, width, 2))
        pts, _ = self.evaluate(packed)  # (T, P, width, 3)
        points = self.to_user(pts[:, patch.astype(np.int64), slot])
        return points, uv, patch

    def surface_grid(self, resolution: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """grid (T, P, R, R, 3) user coordinates (u along axis 2) and uv_axis (R,)."""
        axis = grid_uv(resolution or self.config.outputs.mesh_resolution)
        u, v = np.meshgrid(axis, axis, indexing="ij")
        uv = np.stack([u, v], axis=-1).reshape(1, -1, 2)
        uv = np.broadcast_to(uv, (self.model.n_patches, uv.shape[1], 2))
        pts, _ = self.evaluate(uv)
        r = len(axis)
        return self.to_user(pts).reshape(self.n_frames, -1, r, r, 3), axis

    def project(
        self, frame: int, points: np.ndarray, patch_ok: np.ndarray, dense: int = 40,
        newton_steps: int = 0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each point's nearest atlas point on surface `frame`.

        Nearest of a dense grid (dense x dense per kept patch: about 1/40 of a
        patch's side), then optionally Gauss-Newton steps in (u, v), clipped to
        the unit square (each costs about three atlas evaluations per point).
        Args:
            points: (N, 3) normalised.
        Returns:
            patch (N,) int16 and uv (N, 2) float32.
        """
        base = dense_uv(dense)
        uv_all = np.broadcast_to(base, (self.model.n_patches, len(base), 2))
        dense_pts, _ = self.evaluate(uv_all, frames=[frame])
        kept = np.flatnonzero(patch_ok)
        candidates = dense_pts[0, kept].reshape(-1, 3)
        _, idx = cKDTree(candidates).query(points)
        patch = kept[idx // len(base)].astype(np.int16)
        uv = base[idx % len(base)].astype(np.float32)
        if newton_steps:
            uv = self._refine(frame, points, patch, uv, newton_steps)
        return patch, uv

    @torch.no_grad()
    def _refine(self, frame, points, patch, uv, steps):
        code = self.codes[frame : frame + 1]
        target = torch.as_tensor(points, dtype=torch.float32, device=self.device)
        uv_t = torch.as_tensor(uv, device=self.device)
        n_p = self.model.n_patches
        order = np.argsort(patch, kind="stable")
        counts = np.bincount(patch, minlength=n_p)
        width = int(counts.max())
        # Pack points per patch into a (1, P, width, 2) batch.
        slot = np.zeros(len(patch), dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot[order] = np.arange(len(patch)) - np.repeat(starts, counts)
        p_idx = torch.as_tensor(patch.astype(np.int64), device=self.device)
        s_idx = torch.as_tensor(slot, device=self.device)
        best_uv, best_err = uv_t.clone(), None
        for step in range(steps + 1):
            packed = torch.zeros(1, n_p, width, 2, device=self.device)
            packed[0, p_idx, s_idx] = uv_t
            pts, jac = self.model.decoder(packed, code, jacobian=True)
            x, j = pts[0, p_idx, s_idx], jac[0, p_idx, s_idx]  # (N, 3), (N, 3, 2)
            err = (target - x).pow(2).sum(-1)
            if best_err is None:
                best_err = err
            else:  # keep a step only where it brought the point closer
                better = err < best_err
                best_uv[better], best_err = uv_t[better], torch.where(better, err, best_err)
            if step == steps:
                break
            jtj = j.transpose(1, 2) @ j + 1e-6 * torch.eye(2, device=self.device)
            rhs = (j.transpose(1, 2) @ (target - x).unsqueeze(-1)).squeeze(-1)
            uv_t = (uv_t + torch.linalg.solve(jtj, rhs)).clamp(0.0, 1.0)
        uv_t = best_uv
        return uv_t.cpu().numpy().astype(np.float32)
