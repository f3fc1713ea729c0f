"""The atlas model: a PointNet encoder and P patch decoders with exact Jacobians.

Shapes: B frames, P patches, n UV points per patch, N input points, C the code
size. Lengths are in the solver's normalised units.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


class PointNetEncoder(nn.Module):
    """PointNet: a shared per-point MLP, max-pooling, and an MLP head.

    forward(points (B, N, 3)) -> codes (B, C).

    With `constant` set (`is_dead` said so) it skips everything before the last
    layer and gives what a dead head gives, that layer applied to zeros: its bias.
    """

    def __init__(self, widths: tuple[int, ...], code_size: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        last = 3
        for width in widths:
            layers += [nn.Linear(last, width), nn.ReLU()]
            last = width
        self.per_point = nn.Sequential(*layers[:-1])  # no ReLU before the max-pool
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(last, code_size), nn.ReLU(),
                                  nn.Linear(code_size, code_size))
        self.constant = False

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        if self.constant:
            # Zeros through the last layer, not its bias alone: its weight then gets
            # the zero gradient a dead head gives it, so Adam treats it the same.
            last = self.head[-1]
            return last(points.new_zeros(points.shape[0], last.in_features))
        features = self.per_point(points).max(dim=1).values
        return self.head(features)

    @torch.no_grad()
    def is_dead(self, clouds: list[torch.Tensor]) -> bool:
        """Whether the head's hidden ReLU is zero for every cloud (each (N_k, 3)):
        then the code is the last layer's bias whatever the input, and nothing
        before that layer gets a gradient."""
        return all(bool((self.head[1](self.head[0](self.per_point(cloud).max(dim=0).values))
                         <= 0).all()) for cloud in clouds)


class AtlasDecoder(nn.Module):
    """P patch MLPs from (u, v) and a frame code to R^3, Softplus activations.

    The code enters the first layer as a per-frame, per-patch bias (the same
    function as concatenating it to every UV point, far cheaper). The Jacobian
    J = d x / d(u, v) is propagated exactly in forward mode next to the values.
    No batch norm: it would couple points and break per-point Jacobians.

    Each patch also has an affine skip from (u, v) to R^3,
    x = MLP(u, v, code) + (uv - 1/2) A_p + c_p, which `place_patches` sets to
    flat squares spread over the input surface (a data-dependent start; the
    MLP begins as a small perturbation of it).
    """

    def __init__(self, n_patches: int, code_size: int, widths: tuple[int, ...]) -> None:
        super().__init__()
        self.n_patches = n_patches
        first = widths[0]
        self.uv_weight = nn.Parameter(torch.empty(n_patches, 2, first))
        self.code_to_bias = nn.Linear(code_size, n_patches * first)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        dims = [*widths, 3]
        for d_in, d_out in itertools.pairwise(dims):
            self.weights.append(nn.Parameter(torch.empty(n_patches, d_in, d_out)))
            self.biases.append(nn.Parameter(torch.zeros(n_patches, 1, d_out)))
        self.uv_skip = nn.Parameter(torch.zeros(n_patches, 2, 3))
        self.centre = nn.Parameter(torch.zeros(n_patches, 1, 3))
        self.reset_parameters()

    def reset_parameters(self, output_gain: float = 1.0, uv_gain: float = 1.0) -> None:
        """PyTorch's default Linear initialisation, per patch; the last layer's and
        the UV weights scaled by the gains. The UV weights' default bound
        is that of the concatenated input (u, v, code), 1 / sqrt(2 + C): small,
        so with uv_gain 1 the patches stay nearly affine in (u, v)."""
        bound = uv_gain / math.sqrt(2 + self.code_to_bias.in_features)
        nn.init.uniform_(self.uv_weight, -bound, bound)
        with torch.no_grad():
            self.code_to_bias.reset_parameters()
        for k, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            bound = 1.0 / math.sqrt(weight.shape[1])
            if k == len(self.weights) - 1:
                bound *= output_gain
            nn.init.uniform_(weight, -bound, bound)
            nn.init.uniform_(bias, -bound, bound)

    @torch.no_grad()
    def place_patches(self, centres: torch.Tensor, axes: torch.Tensor) -> None:
        """Set the affine skips: patch p is the square centres[p] + (uv - 1/2) axes[p].

        centres (P, 3); axes (P, 2, 3), the square's two side vectors.
        """
        self.centre.copy_(centres.view_as(self.centre))
        self.uv_skip.copy_(axes)

    def forward(
        self, uv: torch.Tensor, codes: torch.Tensor, jacobian: bool = False,
        jacobian_points: int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Map UV points to 3D.

        Args:
            uv: (P, n, 2) shared by all frames, or (B, P, n, 2), in [0, 1]^2.
            codes: (B, C).
            jacobian: also return J.
            jacobian_points: carry J for the first k <= n UV points of each patch
                only (the two extra passes are then paid on k points); None: all.
        Returns:
            points (B, P, n, 3) and J (B, P, k, 3, 2) (columns d/du, d/dv) or None.
        """
        batch, n_p = codes.shape[0], self.n_patches
        if uv.ndim == 4:
            if uv.shape[:2] != (batch, n_p) or uv.shape[-1] != 2:
                raise ValueError(f"uv must be (B, P, n, 2) with B={batch}, P={n_p}, got "
                                 f"{tuple(uv.shape)}")
            uv_p = uv.transpose(0, 1)  # (P, B, n, 2)
        elif uv.ndim == 3 and uv.shape[0] == n_p and uv.shape[-1] == 2:
            uv_p = uv.unsqueeze(1)  # (P, 1, n, 2)
        else:
            raise ValueError(f"uv must be (P, n, 2) or (B, P, n, 2) with P={n_p}, got "
                             f"{tuple(uv.shape)}")
        n = uv_p.shape[2]
        k = n if jacobian_points is None else max(1, min(jacobian_points, n))
        first = self.uv_weight.shape[2]
        # Work in the layout (P, rows, H), rows = B * n: one batched matmul per layer.
        bias = self.code_to_bias(codes).view(batch, n_p, 1, first).transpose(0, 1)
        z = (torch.matmul(uv_p, self.uv_weight.unsqueeze(1)) + bias).reshape(n_p, batch * n, first)
        tangent = None  # d z / d(u, v) at the first k points: (P, 2, B * k, H)
        if jacobian:
            tangent = self.uv_weight.unsqueeze(2).expand(n_p, 2, batch * k, first)
        for weight, bias_k in zip(self.weights, self.biases, strict=True):
            if tangent is not None:
                z_k = z if k == n else z.view(n_p, batch, n, -1)[:, :, :k].reshape(
                    n_p, batch * k, -1)
                tangent = tangent * torch.sigmoid(z_k).unsqueeze(1)  # softplus' = sigmoid
                d_in = tangent.shape[-1]
                tangent = torch.bmm(tangent.reshape(n_p, 2 * batch * k, d_in), weight)
                tangent = tangent.view(n_p, 2, batch * k, -1)
            z = torch.baddbmm(bias_k, F.softplus(z), weight)
        # The affine skip and the sums in float32 even under a bfloat16 autocast
        # (`Trainer`): coordinates rounded to bfloat16 would be ~1e-3 off.
        with torch.autocast(uv.device.type, enabled=False):
            dtype = self.centre.dtype
            skip = torch.matmul(uv_p.to(dtype) - 0.5, self.uv_skip.unsqueeze(1)) \
                + self.centre.unsqueeze(1)
            points = (z.to(dtype).view(n_p, batch, n, 3) + skip).transpose(0, 1)  # (B, P, n, 3)
        if tangent is None:
            return points, None
        tangent = tangent.to(self.uv_skip.dtype) + self.uv_skip.unsqueeze(2)  # (P, 2, rows, 3)
        jac = tangent.view(n_p, 2, batch, k, 3).permute(2, 0, 3, 4, 1)  # (B, P, k, 3, 2)
        return points, jac


class AtlasModel(nn.Module):
    """Encoder + decoder: point clouds to codes, codes and UV points to atlases.

    With n_frames > 0 each frame also has a learned code offset (init 0):
    code_k = PointNet(points_k) + offset_k, so every frame gets a direct
    gradient from its own fit instead of only through the shared encoder.
    """

    def __init__(
        self,
        n_patches: int,
        code_size: int,
        encoder_widths: tuple[int, ...],
        decoder_widths: tuple[int, ...],
        n_frames: int = 0,
    ) -> None:
        super().__init__()
        self.encoder = PointNetEncoder(encoder_widths, code_size)
        self.decoder = AtlasDecoder(n_patches, code_size, decoder_widths)
        self.frame_offsets = nn.Parameter(torch.zeros(n_frames, code_size))

    def codes(self, points: torch.Tensor, frame_ids: torch.Tensor) -> torch.Tensor:
        """(B, C) codes of point clouds (B, N, 3) of frames frame_ids (B,)."""
        codes = self.encoder(points)
        if self.frame_offsets.shape[0]:
            codes = codes + self.frame_offsets[frame_ids]
        return codes

    @property
    def n_patches(self) -> int:
        return self.decoder.n_patches


def initial_patches(
    points: np.ndarray, n_patches: int, seed: int = 0, geodesic: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Flat squares spread over a point cloud, for `AtlasDecoder.place_patches`.

    Centres by farthest-point sampling; each square spans the two principal
    directions of the points nearest its centre (N / P of them), with sides
    sqrt(12) standard deviations (a uniform square's extent). Nearest in space,
    or with `geodesic` along the surface (`geodesic_nearest`): in space, a
    square at a foot can take in the next foot and span the gap between them.
    Args:
        points: (N, 3).
    Returns:
        centres (P, 3) and axes (P, 2, 3), float32.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    points = np.asarray(points, dtype=np.float64)
    chosen = [int(rng.integers(len(points)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(n_patches - 1):
        chosen.append(int(dist.argmax()))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    centres = points[chosen]
    k = max(8, min(len(points), len(points) // n_patches))
    if geodesic:
        idx = geodesic_nearest(points, np.asarray(chosen), k)
    else:
        _, idx = cKDTree(points).query(centres, k=k)
    axes = np.empty((n_patches, 2, 3))
    for p in range(n_patches):
        local = points[idx[p]] - points[idx[p]].mean(axis=0)
        _, sing, vt = np.linalg.svd(local, full_matrices=False)
        std = sing[:2] / np.sqrt(len(local))
        axes[p] = vt[:2] * (np.sqrt(12.0) * std)[:, None]
    return centres.astype(np.float32), axes.astype(np.float32)


def geodesic_nearest(points: np.ndarray, sources: np.ndarray, k: int,
                     neighbours: int = 8) -> np.ndarray:
    """(S, k) indices of the k points nearest each source along the surface.

    Distances are shortest paths in the graph of each point's `neighbours`
    nearest points, without edges longer than 5x the median nearest-point
    spacing, so two limbs that nearly touch stay apart. Where a source's part
    of the graph has fewer than k points, the rest are taken in Euclidean order.
    points: (N, 3); sources: (S,) indices into points.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    sources = np.asarray(sources)
    n = len(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    if sources.ndim != 1 or len(sources) == 0 or sources.min() < 0 or sources.max() >= n:
        raise ValueError(f"sources must be a non-empty (S,) of indices below {n}")
    if not 1 <= k <= n:
        raise ValueError(f"k must be in [1, {n}], got {k}")
    tree = cKDTree(points)
    dist, idx = tree.query(points, k=min(neighbours + 1, n))
    limit = 5.0 * np.median(dist[:, 1])
    keep = (dist > 0) & (dist <= limit)
    rows = np.repeat(np.arange(n), idx.shape[1])[keep.ravel()]
    graph = coo_matrix((dist[keep], (rows, idx[keep])), shape=(n, n)).tocsr()
    along = dijkstra(graph, directed=False, indices=sources)  # (S, N), inf if apart
    reachable = np.isfinite(along)
    if not reachable.all():
        # Unreachable points rank after every reachable one, by Euclidean distance.
        euclid = np.linalg.norm(points[None, :, :] - points[sources][:, None, :], axis=-1)
        along = np.where(reachable, along, along[reachable].max() + euclid)
    return np.argsort(along, axis=1)[:, :k]
