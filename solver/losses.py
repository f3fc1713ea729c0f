"""Losses of the atlas methods. Shapes as in solver.model; squared lengths in
normalised units."""

from __future__ import annotations

import torch


def chamfer(
    predicted: torch.Tensor,
    target: torch.Tensor,
    predicted_nearest: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Symmetric Chamfer distance with squared distances, per frame.

    Args:
        predicted: (B, M, 3) atlas samples.
        target: (B, N, 3) input points.
        predicted_nearest: optional (B, M, 3), the input point nearest to each
            p_m looked up in a denser cloud than target (solver.nearest); the
            first term then uses it instead of target, without gradient.
    Returns:
        loss (B,) = mean_m min_n |p_m - t_n|^2 + mean_n min_m |p_m - t_n|^2,
        and nearest (B, M) int64: index of the target point nearest to each p_m,
        or None where predicted_nearest is given (that search is then skipped).

    The nearest points are searched without autograd and the distances taken
    again from the gathered points: the same loss and gradient (to both clouds)
    as a minimum through the B x M x N matrix, whose backward then costs
    nothing (steps 10-15% cheaper). Each search runs along the matrix's
    contiguous rows.
    """
    if predicted.ndim != 3 or target.ndim != 3 or predicted.shape[0] != target.shape[0]:
        raise ValueError(f"need (B, M, 3) and (B, N, 3), got {predicted.shape}, {target.shape}")
    if predicted_nearest is not None and predicted_nearest.shape != predicted.shape:
        raise ValueError(f"predicted_nearest must be {tuple(predicted.shape)}, "
                         f"got {tuple(predicted_nearest.shape)}")
    with torch.no_grad():
        of_target = _nearest_index(target, predicted)  # (B, N)
        nearest = _nearest_index(predicted, target) if predicted_nearest is None else None
    if nearest is not None:
        matched = torch.gather(target, 1, nearest.unsqueeze(-1).expand(-1, -1, 3))
    else:
        matched = predicted_nearest.detach()
    to_target = (predicted - matched).pow(2).sum(-1)
    closest = torch.gather(predicted, 1, of_target.unsqueeze(-1).expand(-1, -1, 3))
    to_predicted = (closest - target).pow(2).sum(-1)
    return to_target.mean(dim=1) + to_predicted.mean(dim=1), nearest


def _nearest_index(queries: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """(B, Q, 3), (B, C, 3) -> (B, Q) int64: the candidate nearest to each query.

    Only the order of the distances is used: the argmin over c of
    |x_c|^2 - 2 x_c.q (|q|^2 is the same for every c), one fused product laid
    out (B, Q, C) so that the search runs along contiguous rows (a search down
    the columns of a (B, C, Q) matrix cost 3-4 times as much). Brute force: a
    few hundred to a thousand points a side.
    """
    return torch.baddbmm(candidates.pow(2).sum(-1).unsqueeze(1), queries,
                         candidates.transpose(1, 2), alpha=-2.0).argmin(dim=2)


def metric_tensor(jacobian: torch.Tensor) -> torch.Tensor:
    """g = J^T J. jacobian (..., 3, 2) -> (..., 3): the entries (E, F, G)."""
    ju, jv = jacobian[..., 0], jacobian[..., 1]
    return torch.stack([(ju * ju).sum(-1), (ju * jv).sum(-1), (jv * jv).sum(-1)], dim=-1)


def metric_consistency(efg_a: torch.Tensor, efg_b: torch.Tensor) -> torch.Tensor:
    """Mean squared Frobenius norm of g_a - g_b over UV points (F counts twice).

    efg_a, efg_b: (K, P, n, 3) metrics of the two frames of K pairs at the same
    UV points. Returns a scalar.
    """
    diff = efg_a - efg_b
    frob = diff[..., 0] ** 2 + 2.0 * diff[..., 1] ** 2 + diff[..., 2] ** 2
    return frob.mean()


def jump_hinge(
    points_a: torch.Tensor, points_b: torch.Tensor, allowance: torch.Tensor
) -> torch.Tensor:
    """Mean squared excess of the distance between the same atlas points of two
    frames over an allowance: mean relu(|a - b| - allowance)^2.

    points_a, points_b: (K, M, 3) the two frames of K pairs at the same UV points;
    allowance: (K,) distances, normalised units. Returns a scalar. Zero while
    every point moves less than its pair's allowance, so ordinary motion is
    free and only jumps (a patch swapping places between neighbouring frames)
    are penalised.
    """
    if points_a.shape != points_b.shape or points_a.ndim != 3:
        raise ValueError(f"need two (K, M, 3), got {tuple(points_a.shape)}, "
                         f"{tuple(points_b.shape)}")
    if allowance.shape != points_a.shape[:1]:
        raise ValueError(f"allowance must be ({points_a.shape[0]},), got {tuple(allowance.shape)}")
    distance = (points_a - points_b).pow(2).sum(-1).clamp_min(1e-12).sqrt()
    return torch.relu(distance - allowance[:, None]).pow(2).mean()


def determinant(efg: torch.Tensor) -> torch.Tensor:
    """det g = EG - F^2. efg (..., 3) -> (...)."""
    return efg[..., 0] * efg[..., 2] - efg[..., 1] ** 2


def dsr_distortion(efg: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """The DSR distortion terms (Bednarik et al., CVPR 2020), a scalar.

    Per frame and patch: the deviation of E and G from their means over the
    patch's UV points, and F^2, each divided by det g. efg: (B, P, n, 3).
    """
    det = determinant(efg).clamp_min(eps)
    e, f, g = efg.unbind(-1)
    e_dev = (e - e.mean(dim=2, keepdim=True)) ** 2
    g_dev = (g - g.mean(dim=2, keepdim=True)) ** 2
    return ((e_dev + g_dev + f**2) / det).mean()


def total_area(efg: torch.Tensor) -> torch.Tensor:
    """Surface area of each frame's atlas (B,): sum over patches of the mean of
    sqrt(det g) over the unit square. efg: (B, P, n, 3)."""
    return determinant(efg).clamp_min(0).sqrt().mean(dim=2).sum(dim=1)


def rigid_target_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared distance between atlas points and their rigid targets.

    predicted, target: (..., 3); target carries no gradient.
    """
    return (predicted - target.detach()).pow(2).sum(-1).mean()
