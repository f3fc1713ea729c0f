"""Random rigid motions for L_rigid (torch)."""

from __future__ import annotations

import math

import torch


def random_rigid(
    count: int, max_translation: float, generator: torch.Generator, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """`count` random rigid motions x -> R x + T.

    Axis uniform on the upper (z >= 0) hemisphere, angle uniform in [-pi, pi),
    translation uniform in the cube [-max_translation, max_translation]^3.
    Returns R (count, 3, 3) and T (count, 3), float32 on `device`.
    """
    axis = torch.randn(count, 3, generator=generator)
    axis[:, 2] = axis[:, 2].abs()
    axis = axis / axis.norm(dim=1, keepdim=True).clamp_min(1e-12)
    angle = (torch.rand(count, generator=generator) * 2.0 - 1.0) * math.pi
    translation = (torch.rand(count, 3, generator=generator) * 2.0 - 1.0) * max_translation
    return axis_angle_matrix(axis, angle).to(device), translation.to(device)


def axis_angle_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. axis (K, 3) unit vectors, angle (K,) radians -> (K, 3, 3)."""
    x, y, z = axis.unbind(1)
    zero = torch.zeros_like(x)
    cross = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=axis.dtype).expand_as(cross)
    s, c = torch.sin(angle)[:, None, None], torch.cos(angle)[:, None, None]
    return eye + s * cross + (1.0 - c) * (cross @ cross)
