"""Where the correspondence error of a kept reconstruction comes from.

Scores the EVALUATION.md pairs split by frame gap |A - B|, the "self pairs"
A = B (what the fit and the 3,125-point resolution alone cost: no method can
do better on the other pairs), the share of gross errors (above the largest
AUC threshold, sqrt(0.02)), and the atlas patches those errors go through.

    python bench/accuracy.py walking_cat --keep /tmp/rec
    python bench/diagnose.py /tmp/rec walking_cat
    python bench/diagnose.py /tmp/rec walking_cat --variant rotated
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import DATA, rotated
from solver.evaluation import GROSS_ERROR as GROSS
from solver.evaluation import atlas_transfer, draw_pairs, normalise_vertices
from solver.evaluation import pck_auc as auc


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

    with np.load(DATA / f"{args.sequence}.npz") as data:
        gt = normalise_vertices(data["vertices"]).astype(np.float64)
    if args.variant == "rotated":
        gt = rotated(gt)
    with np.load(args.output / "reconstruction.npz") as rec:
        predicted, patch = rec["points"].astype(np.float64), rec["patch"]
    pred_trees = [cKDTree(p) for p in predicted]
    gt_trees = [cKDTree(g) for g in gt]

    def errors(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        j, k = atlas_transfer(pred_trees[a], gt[a], predicted[b], gt_trees[b])
        return np.linalg.norm(gt[b][k] - gt[b], axis=1), patch[j]

    bins = [(1, 1), (2, 5), (6, 15), (16, len(gt))]
    by_gap: dict[tuple[int, int], list[np.ndarray]] = {b: [] for b in bins}
    everything, gross_patch = [], []
    for a, b in draw_pairs(len(gt), args.pairs):
        err, via = errors(int(a), int(b))
        everything.append(err)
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


if __name__ == "__main__":
    main()
