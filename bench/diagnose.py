"""Where the correspondence error of a kept reconstruction comes from.

Scores the docs/evaluation.md pairs split by frame gap |A - B|, the "self pairs"
A = B (what the fit and the 3,125-point resolution alone cost: no method can
do better on the other pairs), the share of gross errors (above the largest
AUC threshold, sqrt(0.02)), and the atlas patches those errors go through.
Then the coverage: the error by how far each vertex of A lies from the
nearest of A's 3,125 predicted points (a vertex in a gap between patches
matches a far point), and the atlas's area against the ground truth's.

    python bench/accuracy.py walking_cat --keep /tmp/rec
    python bench/diagnose.py /tmp/rec walking_cat
    python bench/diagnose.py /tmp/rec walking_cat --variant rotated
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import ground_truth
from solver.evaluation import GROSS_ERROR as GROSS
from solver.evaluation import atlas_transfer, draw_pairs
from solver.evaluation import pck_auc as auc
from solver.gltf import grid_mesh


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("output", type=Path, help="a folder kept by bench/accuracy.py --keep")
    parser.add_argument("sequence", help="its name in ../shared/data")
    parser.add_argument("--variant", default="plain", choices=["plain", "rotated", "noisy"])
    parser.add_argument("--pairs", type=int, default=500)
    parser.add_argument("--from-middle", type=int, default=0, metavar="STEP",
                        help="also print the AUC of (middle frame, k) for every STEP-th frame k: "
                             "where along the progressive chain the frames stop agreeing")
    args = parser.parse_args()

    gt, faces = ground_truth(args.sequence, args.variant, dtype=np.float64)
    with np.load(args.output / "reconstruction.npz") as rec:
        predicted, patch = rec["points"].astype(np.float64), rec["patch"]
    pred_trees = [cKDTree(p) for p in predicted]
    gt_trees = [cKDTree(g) for g in gt]

    def errors(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        j, k = atlas_transfer(pred_trees[a], gt[a], predicted[b], gt_trees[b])
        return np.linalg.norm(gt[b][k] - gt[b], axis=1), patch[j]

    # Per frame (V,): the distance from each vertex to the nearest predicted point.
    coverage = [tree.query(g)[0] for tree, g in zip(pred_trees, gt, strict=True)]

    bins = [(1, 1), (2, 5), (6, 15), (16, len(gt))]
    by_gap: dict[tuple[int, int], list[np.ndarray]] = {b: [] for b in bins}
    everything, gross_patch, covered = [], [], []
    for a, b in draw_pairs(len(gt), args.pairs):
        err, via = errors(int(a), int(b))
        everything.append(err)
        covered.append(coverage[int(a)])
        gross_patch.append(via[err > GROSS])
        gap = abs(int(a) - int(b))
        by_gap[next(r for r in bins if r[0] <= gap <= r[1])].append(err)
    err = np.concatenate(everything)
    print(f"{'pairs':<22}{'n':>5}{'sL2':>8}{'AUC':>8}")
    print(f"{'all':<22}{args.pairs:>5}{err.mean() * 1e3:8.2f}{auc(err):8.2f}")
    for (lo, hi), parts in by_gap.items():
        if parts:
            e = np.concatenate(parts)
            print(f"{f'gap {lo}-{hi}':<22}{len(parts):>5}{e.mean() * 1e3:8.2f}{auc(e):8.2f}")
    selfs = np.concatenate([errors(k, k)[0] for k in range(len(gt))])
    print(f"{'self (A = B)':<22}{len(gt):>5}{selfs.mean() * 1e3:8.2f}{auc(selfs):8.2f}")
    print(f"\nmedian error {np.median(err) * 1e3:.1f}, p90 {np.percentile(err, 90) * 1e3:.1f}, "
          f"p99 {np.percentile(err, 99) * 1e3:.1f} (x 1e3)")
    print(f"gross errors (> {GROSS:.3f}): {np.mean(err > GROSS) * 100:.2f}% of vertex matches")
    if args.from_middle:
        middle = len(gt) // 2
        print(f"\nAUC of (middle frame {middle}, k), and the patch with most gross errors:")
        for k in range(0, len(gt), args.from_middle):
            e, via = errors(middle, k)
            worst = np.bincount(via[e > GROSS].astype(np.int64), minlength=1).argmax() \
                if (e > GROSS).any() else -1
            print(f"  k {k:4d}  AUC {auc(e):6.2f}  gross {np.mean(e > GROSS) * 100:5.1f}%  "
                  f"worst patch {worst}")
    counts = np.bincount(np.concatenate(gross_patch).astype(np.int64),
                         minlength=int(patch.max()) + 1)
    if counts.sum():
        top = np.argsort(-counts)[:5]
        print("  through patches: " + ", ".join(
            f"{p}: {counts[p] / counts.sum() * 100:.0f}%" for p in top if counts[p]))
    print_coverage(err, np.concatenate(covered))
    surface = args.output / "surface.npz"
    if surface.exists():
        with np.load(surface) as data:
            grid, uv_axis, patch_ok = data["grid"], data["uv_axis"], data["patch_ok"]
        atlas = np.mean([trimesh.Trimesh(*grid_mesh(g, uv_axis, patch_ok)[:2], process=False).area
                         for g in grid])
        truth = np.mean([trimesh.Trimesh(v, faces, process=False).area for v in gt])
        print(f"atlas area {atlas:.3f} (the surface grids), ground truth {truth:.3f}: "
              f"{atlas / truth * 100:.0f}%, mean over frames")


def print_coverage(err: np.ndarray, covered: np.ndarray) -> None:
    """The scored matches by coverage: err and covered (M,), each match's error
    and the distance from its vertex of A to the nearest predicted point of A."""
    print(f"\ncoverage (vertex of A to the nearest predicted point of A): mean "
          f"{covered.mean() * 1e3:.1f}, p90 {np.percentile(covered, 90) * 1e3:.1f} (x 1e3)")
    print(f"{'coverage (x 1e3)':<22}{'matches':>8}{'sL2':>8}{'AUC':>8}")
    edges = [0.0, 0.005, 0.01, 0.015, 0.02, np.inf]
    for lo, hi in itertools.pairwise(edges):
        inside = (covered >= lo) & (covered < hi)
        if inside.any():
            label = f"{lo * 1e3:.0f}-{hi * 1e3:.0f}" if np.isfinite(hi) else f"{lo * 1e3:.0f}+"
            print(f"{label:<22}{inside.mean() * 100:7.1f}%{err[inside].mean() * 1e3:8.2f}"
                  f"{auc(err[inside]):8.2f}")


if __name__ == "__main__":
    main()
