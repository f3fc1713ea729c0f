"""Refinement: the atlas's surface grids as explicit meshes with one shared rest shape.

The neural atlas ties a frame's metric only to its neighbours' (|i - j| <=
delta), so material points slide a little along the surface from frame to
frame. The refinement ties every frame to every other: each patch's R x R
grid keeps its vertices and connectivity in every frame (so (patch, u, v)
keeps naming one material point), the vertex positions of each frame are
the variables, initialised from the trained atlas, and one *rest shape* (a
position per vertex, shared by all frames) is a variable too. The energy:

    E = mean_t [ chamfer_t(X_t, cloud_t) ]
        + alpha_arap * mean_{t,i,j} rho( |(x_tj - x_ti) - R_ti (y_j - y_i)|^2 / h^2 )
        + alpha_metric * mean_{t,e} rho_m( |e_t|^2 / L0_e - exp(lambda_e) )
        + alpha_smooth * mean_t |Lap(X_t - X0_t)|^2 / h^2

- chamfer_t: point-to-surface both ways, on the grid's vertices and quad
  centres against the frame's input cloud (nearest points refreshed every
  few steps, ICP style);
- the rigidity term (as-rigid-as-possible, Sorkine and Alexa 2007, against a
  rest shape y shared by all frames): every vertex i has a ring of
  neighbours j drawn within arap_radius in the atlas's middle frame, on any
  patch, so rings stitch the patches together; each frame's ring must be a
  rotated copy of the rest ring, R_ti the best rotation (Procrustes, refreshed
  with the matches). rho(s) = sqrt(s + c^2) - c, so a joint may bend where the
  data says so. Unlike edge lengths this sees a slide: a ring that slid along
  a curved surface no longer has the rest ring's shape;
- the shared rest metric (off in the preset: the sequences stretch, and a
  metric prior pays for a stretch by sliding material, docs/refinement.md):
  one rest squared length L0_e exp(lambda_e) per grid edge (u, v and both
  diagonals), rho_m(r) = sqrt(r^2 + c^2) - c;
- Lap is the grid Laplacian of the displacement from the atlas (off in the
  preset), h^2 the mean squared grid edge length.

All lengths in normalised units (the first frame's largest bounding-box side
is 1). Shapes: T frames, P patches, K kept patches, R grid resolution.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from pykdtree.kdtree import KDTree

from solver.optimize import Cancelled


@dataclass
class RefineSettings:
    """The refinement's weights and budget (normalised units).

    iterations: Adam steps over all frames at once.
    alpha_arap, alpha_metric, alpha_smooth: the weights of E above.
    arap_radius, arap_neighbours: the rigidity rings (normalised units, at least
        two grid spacings; count).
    arap_robust: c of the rigidity's robust penalty (on squared residuals / h^2).
    robust: c of the metric's robust penalty on relative squared-length residuals.
    match_every: steps between nearest-point refreshes.
    learning_rate: Adam's, in normalised length units per step.
    """

    iterations: int = 300
    alpha_metric: float = 0.0
    alpha_smooth: float = 0.0
    robust: float = 0.05
    match_every: int = 5
    learning_rate: float = 4e-3
    cloud_points: int = 4000  # input points of each frame drawn at each refresh
    alpha_arap: float = 1e-3
    arap_radius: float = 0.06
    arap_neighbours: int = 12
    arap_robust: float = 1.0


@dataclass
class RefineResult:
    """grid (T, P, R, R, 3) refined, user coordinates (collapsed patches as they
    were); history: {iteration, elapsed_s, losses...} every log step; wall_s."""

    grid: np.ndarray
    history: list[dict] = field(default_factory=list)
    wall_s: float = 0.0


def grid_edges(n_patches: int, resolution: int) -> np.ndarray:
    """(E, 2) int64 vertex pairs of K patch grids flattened as (K, R, R): the
    u edges, the v edges and both diagonals of every quad."""
    r = resolution
    idx = np.arange(n_patches * r * r).reshape(n_patches, r, r)
    pairs = [
        (idx[:, :-1, :], idx[:, 1:, :]),  # along u
        (idx[:, :, :-1], idx[:, :, 1:]),  # along v
        (idx[:, :-1, :-1], idx[:, 1:, 1:]),  # diagonal
        (idx[:, 1:, :-1], idx[:, :-1, 1:]),  # anti-diagonal
    ]
    return np.concatenate([np.stack([a.ravel(), b.ravel()], axis=1) for a, b in pairs])


def arap_rings(x0: np.ndarray, neighbours: int, radius: float, pool: int = 48,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each vertex's ring for the rigidity term, from the middle frame of x0
    (T, K, R, R, 3), normalised units: `neighbours` vertices drawn from its
    `pool` nearest (any patch) within radius. Returns centre (N,) int64, ring
    (N, k) int64 and weight (N, k) float32 (0 where a slot found no vertex)."""
    middle = np.ascontiguousarray(x0[len(x0) // 2].reshape(-1, 3), dtype=np.float32)
    pool = min(pool, len(middle) - 1)
    neighbours = min(neighbours, pool)
    dist, near = KDTree(middle).query(middle, k=pool + 1)
    dist, near = dist.reshape(len(middle), -1), near.reshape(len(middle), -1)
    rng = np.random.default_rng(seed)
    score = np.where(dist[:, 1:] <= radius, rng.random(dist[:, 1:].shape), np.inf)
    pick = np.argsort(score, axis=1)[:, :neighbours]
    weight = (np.take_along_axis(score, pick, 1) < np.inf).astype(np.float32)
    ring = np.take_along_axis(near[:, 1:], pick, 1).astype(np.int64)
    return np.arange(len(middle), dtype=np.int64), ring, weight


ARAP_FRAME_CHUNK = 8  # frames of the rigidity term a backward pass holds at once


def _rigidity(x: torch.Tensor, rest: torch.Tensor, centre: torch.Tensor, ring: torch.Tensor,
              weight: torch.Tensor, rotations: torch.Tensor, refresh: bool) -> torch.Tensor:
    """Squared residuals (C, N, k) of C frames' rings (x (C, K, R, R, 3)) against the
    rest shape's (rest (N, 3)) after each ring's best rotation; with refresh, the
    rotations (C, N, 3, 3), a view into the caller's, are recomputed first
    (weighted Procrustes, no gradient)."""
    flat = x.reshape(len(x), -1, 3)
    e_t = flat[:, ring] - flat[:, centre, None]  # (C, N, k, 3)
    e_rest = rest[ring] - rest[centre, None]  # (N, k, 3)
    if refresh:
        with torch.no_grad():
            cov = torch.einsum("nki,tnkj->tnij", e_rest * weight[..., None], e_t)
            u, _, vh = torch.linalg.svd(cov)
            flip = torch.sign(torch.linalg.det(u @ vh))
            u = torch.cat([u[..., :2], u[..., 2:] * flip[..., None, None]], dim=-1)
            rotations.copy_((u @ vh).transpose(-1, -2))  # rest edges to frame t's
    rotated = torch.einsum("tnij,nkj->tnki", rotations, e_rest)
    return (e_t - rotated).pow(2).sum(-1)


def _samples(x: torch.Tensor) -> torch.Tensor:
    """(T, K, R, R, 3) vertices -> (T, S, 3) surface samples: the vertices and the
    quad centres (S = K R^2 + K (R-1)^2)."""
    t = x.shape[0]
    centres = 0.25 * (x[:, :, :-1, :-1] + x[:, :, 1:, :-1] + x[:, :, :-1, 1:] + x[:, :, 1:, 1:])
    return torch.cat([x.reshape(t, -1, 3), centres.reshape(t, -1, 3)], dim=1)


def _laplacian(d: torch.Tensor) -> torch.Tensor:
    """Second differences along u and v of (T, K, R, R, 3), concatenated flat."""
    du = d[:, :, 2:] - 2 * d[:, :, 1:-1] + d[:, :, :-2]
    dv = d[:, :, :, 2:] - 2 * d[:, :, :, 1:-1] + d[:, :, :, :-2]
    return torch.cat([du.reshape(-1, 3), dv.reshape(-1, 3)])


def refine_surface(
    grid: np.ndarray,
    clouds: list[np.ndarray],
    patch_ok: np.ndarray,
    scale: float,
    settings: RefineSettings | None = None,
    *,
    seed: int = 0,
    on_log: Callable[[int, dict[str, float], float], None] | None = None,
    log_every: int = 25,
    should_stop: Callable[[], bool] | None = None,
) -> RefineResult:
    """Refine an atlas's surface grids against the input clouds (see the module).

    Args:
        grid: (T, P, R, R, 3) the atlas's grids, user coordinates.
        clouds: T input clouds (N_k, 3), user coordinates.
        patch_ok: (P,) bool, False for collapsed patches (left as they are).
        scale: the user length of one normalised unit (solver.optimize).
        settings: weights and budget; RefineSettings() when None.
        on_log: called with (iteration, mean losses since the last call,
            elapsed seconds) every log_every steps.
        should_stop: checked before every step; True raises solver.optimize.Cancelled.
    Returns:
        RefineResult with the refined grid in user coordinates.
    """
    settings = settings or RefineSettings()
    grid = np.asarray(grid)
    if grid.ndim != 5 or grid.shape[2] != grid.shape[3] or grid.shape[4] != 3:
        raise ValueError(f"grid must be (T, P, R, R, 3), got {grid.shape}")
    n_frames, n_patches, r = grid.shape[0], grid.shape[1], grid.shape[2]
    if len(clouds) != n_frames:
        raise ValueError(f"need {n_frames} clouds, got {len(clouds)}")
    patch_ok = np.asarray(patch_ok, dtype=bool)
    if patch_ok.shape != (n_patches,):
        raise ValueError(f"patch_ok must be ({n_patches},), got {patch_ok.shape}")
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    kept = np.flatnonzero(patch_ok)
    started = time.monotonic()
    if settings.iterations == 0 or kept.size == 0:
        return RefineResult(grid=grid.astype(np.float32), wall_s=0.0)

    origin = np.asarray(clouds[0], dtype=np.float64).mean(axis=0)
    x0 = torch.from_numpy(((grid[:, kept] - origin) / scale).astype(np.float32))
    clouds_n = [np.ascontiguousarray((np.asarray(c, np.float64) - origin) / scale,
                                     dtype=np.float32) for c in clouds]
    cloud_trees = [KDTree(c) for c in clouds_n]
    cloud_t = [torch.from_numpy(c) for c in clouds_n]

    edges = torch.from_numpy(grid_edges(kept.size, r))
    x = x0.clone().requires_grad_(True)

    def squared_lengths(v: torch.Tensor) -> torch.Tensor:  # (T, E)
        flat = v.reshape(n_frames, -1, 3)
        return (flat[:, edges[:, 0]] - flat[:, edges[:, 1]]).pow(2).sum(-1)

    with torch.no_grad():
        start_lengths = squared_lengths(x0)
        rest0 = start_lengths.median(dim=0).values
        rest0 = rest0.clamp_min(1e-3 * float(rest0.mean()))  # near-degenerate edges
        spacing2 = float(start_lengths.mean())  # h^2
    log_rest = torch.zeros_like(rest0, requires_grad=True)
    variables = [x, log_rest] if settings.alpha_metric > 0 else [x]
    if settings.alpha_arap > 0:
        radius = max(settings.arap_radius, 2.0 * spacing2**0.5)  # a coarse grid's rings
        centre, ring, ring_w = (torch.from_numpy(a) for a in arap_rings(
            x0.numpy(), settings.arap_neighbours, radius, seed=seed))
        rest_shape = x0[n_frames // 2].reshape(-1, 3).clone().requires_grad_(True)
        variables.append(rest_shape)
        rotations = torch.zeros((n_frames, len(centre), 3, 3))  # refreshed with the matches
    optimiser = torch.optim.Adam(variables, lr=settings.learning_rate)
    rng = np.random.default_rng(seed)
    c = settings.robust

    history: list[dict] = []
    sums: dict[str, float] = {}
    count = 0
    surface_match: list[torch.Tensor] = []
    cloud_pick: list[torch.Tensor] = []
    cloud_match: list[torch.Tensor] = []
    for it in range(settings.iterations):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped at refinement step {it}")
        lr = settings.learning_rate * 0.5 * (1 + np.cos(np.pi * it / settings.iterations))
        for group in optimiser.param_groups:
            group["lr"] = lr
        samples = _samples(x)  # (T, S, 3)
        if it % settings.match_every == 0:
            surface_match, cloud_pick, cloud_match = [], [], []
            detached = samples.detach().numpy()
            for k in range(n_frames):
                _, near = cloud_trees[k].query(detached[k])
                surface_match.append(cloud_t[k][torch.from_numpy(near.astype(np.int64))])
                n = len(clouds_n[k])
                pick = rng.choice(n, min(n, settings.cloud_points), replace=False)
                _, near_s = KDTree(np.ascontiguousarray(detached[k])).query(clouds_n[k][pick])
                cloud_pick.append(cloud_t[k][torch.from_numpy(pick)])
                cloud_match.append(torch.from_numpy(near_s.astype(np.int64)))
        to_cloud = (samples - torch.stack(surface_match)).pow(2).sum(-1).mean()
        from_cloud = torch.stack([
            (samples[k, cloud_match[k]] - cloud_pick[k]).pow(2).sum(-1).mean()
            for k in range(n_frames)]).mean()
        terms = {"chamfer": to_cloud + from_cloud}
        if settings.alpha_metric > 0:
            residual = squared_lengths(x) / rest0 - torch.exp(log_rest)
            terms["metric"] = (torch.sqrt(residual.pow(2) + c * c) - c).mean()
        if settings.alpha_smooth > 0:
            terms["smooth"] = _laplacian(x - x0).pow(2).sum(-1).mean() / spacing2
        total = terms["chamfer"] + settings.alpha_metric * terms.get("metric", 0.0) \
            + settings.alpha_smooth * terms.get("smooth", 0.0)
        optimiser.zero_grad(set_to_none=True)
        total.backward()
        if settings.alpha_arap > 0:
            arap = torch.zeros(())
            # Frame by frame chunks, each with its own backward: the rings' tensors
            # (frames x vertices x ring) never exist for all frames at once.
            for lo in range(0, n_frames, ARAP_FRAME_CHUNK):
                part = _rigidity(x[lo:lo + ARAP_FRAME_CHUNK], rest_shape, centre, ring, ring_w,
                                 rotations[lo:lo + ARAP_FRAME_CHUNK],
                                 it % settings.match_every == 0) / spacing2
                part = (torch.sqrt(part + settings.arap_robust ** 2) - settings.arap_robust) \
                    * ring_w
                part = part.sum() / (ring_w.sum().clamp_min(1) * n_frames)
                (settings.alpha_arap * part).backward()
                arap = arap + part.detach()
            terms["arap"] = arap
            total = total.detach() + settings.alpha_arap * arap
        optimiser.step()
        losses = {"total": float(total.detach()),
                  **{name: float(value.detach()) for name, value in terms.items()}}
        for key, value in losses.items():
            sums[key] = sums.get(key, 0.0) + value
        count += 1
        if (it + 1) % log_every == 0 or it + 1 == settings.iterations:
            mean = {k: v / count for k, v in sums.items()}
            elapsed = time.monotonic() - started
            history.append({"iteration": it + 1, "elapsed_s": round(elapsed, 3), **mean})
            sums, count = {}, 0
            if on_log is not None:
                on_log(it + 1, mean, elapsed)

    out = grid.astype(np.float32).copy()
    out[:, kept] = (x.detach().numpy().astype(np.float64) * scale + origin).astype(np.float32)
    return RefineResult(grid=out, history=history, wall_s=time.monotonic() - started)
