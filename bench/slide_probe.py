"""Where a kept run's correspondence error comes from, and which prior prefers the truth.

Reads a folder kept by `bench/accuracy.py --keep` and the sequence's ground
truth. Every grid vertex of every frame is projected onto that frame's
ground-truth mesh (closest point: face and barycentric coordinates) and
carried to frame 0: the material point Y(t) that the reconstruction names
there. Then it prints

- the scores of the protocol (docs/evaluation.md) for the prediction, for the
  prediction moved onto the true surface (its fit error removed, its slides
  kept) and for the *oracle*, every vertex held at its mean material point
  over the frames (slides removed): how much of the error is fit and how much
  is material sliding along the surface;
- the energy of two priors on the prediction (on the true surface) and on the
  oracle: the shared metric (relative change of the grid's edge lengths
  against their median over frames) and the rigidity against one rest shape
  (as-rigid-as-possible residual of each vertex's neighbourhood against the
  middle frame's). A prior that prefers the truth gives the oracle the lower
  energy.

    python bench/accuracy.py walking_cat --keep /tmp/cat
    python bench/slide_probe.py /tmp/cat walking_cat [--surface surface_unrefined.npz]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh
from pykdtree.kdtree import KDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import ground_truth
from bench.refine_probe import gap_auc
from solver.correspondence import sample_frames
from solver.evaluation import evaluate_atlas
from solver.refine import grid_edges


def carry(points: np.ndarray, source: np.ndarray, target: np.ndarray,
          faces: np.ndarray) -> np.ndarray:
    """(T, N, 3) points -> (T, N, 3): each frame's points projected onto the mesh
    source[t] (closest point, face and barycentric coordinates) and placed at the
    same face and barycentric coordinates of target[t] (both (T, V, 3))."""
    out = np.empty_like(points)
    for t in range(len(points)):
        mesh = trimesh.Trimesh(source[t], faces, process=False)
        closest, _, tri = trimesh.proximity.closest_point(mesh, points[t])
        bary = trimesh.triangles.points_to_barycentric(source[t][faces[tri]], closest)
        out[t] = np.einsum("nk,nkd->nd", bary, target[t][faces[tri]])
    return out


def metric_energy(vertices: np.ndarray, n_patches: int, resolution: int) -> float:
    """Median over edges and frames of |length / median length - 1| (vertices (T, N, 3))."""
    edges = grid_edges(n_patches, resolution)
    length = np.linalg.norm(vertices[:, edges[:, 0]] - vertices[:, edges[:, 1]], axis=-1)
    return float(np.median(np.abs(length / np.median(length, axis=0) - 1)))


def rigidity_energy(vertices: np.ndarray, radius: float, sample: int = 1500) -> float:
    """Median over vertices and frames of the mean ARAP residual of a vertex's
    neighbourhood (32 nearest within radius in the middle frame) against the
    middle frame's, after the best rotation (vertices (T, N, 3), same units)."""
    mid = len(vertices) // 2
    base = np.ascontiguousarray(vertices[mid], dtype=np.float32)
    dist, near = KDTree(base).query(base, k=32)
    pick = np.random.default_rng(0).choice(len(base), min(sample, len(base)), replace=False)
    weight = (dist[pick] <= radius)[..., None]
    count = weight.sum(axis=1, keepdims=True)
    residuals = []
    for t in range(len(vertices)):
        if t == mid:
            continue
        a, b = vertices[mid][near[pick]], vertices[t][near[pick]]
        a = a - (a * weight).sum(1, keepdims=True) / count
        b = b - (b * weight).sum(1, keepdims=True) / count
        u, _, vt = np.linalg.svd(np.einsum("ski,skj->sij", a * weight, b))
        u[:, :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
        r = np.linalg.norm(np.einsum("ski,sij->skj", a, u @ vt) - b, axis=-1)
        residuals.append((r * weight[..., 0]).sum(1) / count[:, 0, 0])
    return float(np.median(residuals))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("output", type=Path)
    parser.add_argument("sequence")
    parser.add_argument("--variant", default="plain", choices=["plain", "rotated"])
    parser.add_argument("--surface", default="surface.npz")
    parser.add_argument("--radius", type=float, default=0.06)
    args = parser.parse_args()

    gt, faces = ground_truth(args.sequence, args.variant, dtype=np.float64)
    with np.load(args.output / "reconstruction.npz") as rec:
        uv, patch = rec["uv"], rec["patch"]
    with np.load(args.output / args.surface) as surface:
        grid, patch_ok = surface["grid"].astype(np.float64), surface["patch_ok"]
    n_frames, n_kept, resolution = len(grid), int(patch_ok.sum()), grid.shape[2]
    vertices = grid[:, patch_ok].reshape(n_frames, -1, 3)

    first = np.broadcast_to(gt[0], gt.shape)
    material = carry(vertices, gt, first, faces)  # the material points, in frame 0
    on_surface = carry(material, first, gt, faces)
    held = np.repeat(material.mean(axis=0, keepdims=True), n_frames, axis=0)
    oracle = carry(held, first, gt, faces)
    slide = np.linalg.norm(material - held, axis=-1)
    print(f"{args.output} {args.surface}: material slide from its mean over frames "
          f"x1e3: mean {slide.mean() * 1e3:.2f}, 90th percentile "
          f"{np.percentile(slide, 90) * 1e3:.2f}")

    def sample(flat: np.ndarray) -> np.ndarray:
        full = grid.copy()
        full[:, patch_ok] = flat.reshape(n_frames, n_kept, resolution, resolution, 3)
        return sample_frames(full, patch, uv).astype(np.float32)

    print(f"{'':<22}{'sL2':>7}{'AUC':>8}{'gap<=5':>8}{'6-15':>7}{'>15':>7}"
          f"{'metric':>9}{'rigidity':>10}")
    for name, flat in (("prediction", vertices), ("on the true surface", on_surface),
                       ("oracle (no slide)", oracle)):
        points = sample(flat)
        scores = evaluate_atlas(points, gt.astype(np.float32))
        gaps = " ".join(f"{g:6.2f}" for g in gap_auc(points, gt.astype(np.float32)))
        priors = (f"{metric_energy(flat, n_kept, resolution):9.4f}"
                  f"{rigidity_energy(flat, args.radius) * 1e3:10.3f}")
        print(f"{name:<22}{scores.sL2:7.2f}{scores.AUC:8.2f}  {gaps}{priors}")
    print("metric: median relative edge-length change; rigidity: median ARAP residual "
          f"x1e3 (radius {args.radius:.2f})")


if __name__ == "__main__":
    main()
