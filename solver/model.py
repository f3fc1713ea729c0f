"""The atlas model: a PointNet encoder and P patch decoders with exact Jacobians.

Shapes: B frames, P patches, n UV points per patch, N input points, C the code
size. Lengths are in the solver's normalised units.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn
from torch.nn import functional as F


class PointNetEncoder(nn.Module):
    """PointNet: a shared per-point MLP, max-pooling, and an MLP head.

    forward(points (B, N, 3)) -> codes (B, C).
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

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        features = self.per_point(points).amax(dim=1)
        return self.head(features)


class AtlasDecoder(nn.Module):
    """P patch MLPs from (u, v) and a frame code to R^3, Softplus activations.

    The code enters the first layer as a per-frame, per-patch bias (the same
    function as concatenating it to every UV point, far cheaper). The Jacobian
    J = d x / d(u, v) is propagated exactly in forward mode next to the values.
    No batch norm: it would couple points and break per-point Jacobians.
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
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """PyTorch's default Linear initialisation, per patch."""
        bound = 1.0 / math.sqrt(2 + self.code_to_bias.in_features)
        nn.init.uniform_(self.uv_weight, -bound, bound)
        for weight, bias in zip(self.weights, self.biases, strict=True):
            bound = 1.0 / math.sqrt(weight.shape[1])
            nn.init.uniform_(weight, -bound, bound)
            nn.init.uniform_(bias, -bound, bound)

    def forward(
        self, uv: torch.Tensor, codes: torch.Tensor, jacobian: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Map UV points to 3D.

        Args:
            uv: (P, n, 2) shared by all frames, or (B, P, n, 2), in [0, 1]^2.
            codes: (B, C).
            jacobian: also return J.
        Returns:
            points (B, P, n, 3) and J (B, P, n, 3, 2) (columns d/du, d/dv) or None.
        """
        batch = codes.shape[0]
        if uv.ndim == 3:
            uv = uv.unsqueeze(0).expand(batch, -1, -1, -1)
        if uv.shape[:2] != (batch, self.n_patches) or uv.shape[-1] != 2:
            raise ValueError(f"uv must be (B, P, n, 2) with P={self.n_patches}, got {uv.shape}")
        first = self.uv_weight.shape[2]
        bias = self.code_to_bias(codes).view(batch, self.n_patches, 1, first)
        z = torch.matmul(uv, self.uv_weight) + bias  # (B, P, n, H)
        tangent = None
        if jacobian:  # d z / d(u, v): (B, P, 2, n, H), constant for the first layer
            tangent = self.uv_weight.unsqueeze(0).unsqueeze(3).expand(
                batch, -1, -1, uv.shape[2], -1
            )
        for weight, bias_k in zip(self.weights, self.biases, strict=True):
            if tangent is not None:
                tangent = tangent * torch.sigmoid(z).unsqueeze(2)  # softplus' = sigmoid
                tangent = torch.matmul(tangent, weight.unsqueeze(1))
            z = torch.matmul(F.softplus(z), weight) + bias_k
        if tangent is None:
            return z, None
        return z, tangent.permute(0, 1, 3, 4, 2)  # (B, P, n, 3, 2)


class AtlasModel(nn.Module):
    """Encoder + decoder: point clouds to codes, codes and UV points to atlases."""

    def __init__(
        self,
        n_patches: int,
        code_size: int,
        encoder_widths: tuple[int, ...],
        decoder_widths: tuple[int, ...],
    ) -> None:
        super().__init__()
        self.encoder = PointNetEncoder(encoder_widths, code_size)
        self.decoder = AtlasDecoder(n_patches, code_size, decoder_widths)

    @property
    def n_patches(self) -> int:
        return self.decoder.n_patches
