"""How well the quality report (solver.quality) finds the broken runs and frames.

For each folder kept by bench/accuracy.py --keep: the protocol's AUC and
share of gross matches (docs/evaluation.md: errors above sqrt(0.02), 500 pairs),
the report's verdict and worst frame, and per frame the report's seam
strain against the ground truth's share of gross matches with the middle
frame (a frame is broken above 1%).

    python bench/accuracy.py walking_cat --seed 2 --keep /tmp/r/cat2
    python bench/quality_probe.py walking_cat /tmp/r/cat2 /tmp/r/cat3
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import ground_truth
from solver.evaluation import GROSS_ERROR, atlas_transfer, draw_pairs, pck_auc
from solver.quality import QualitySettings, assess


def protocol_errors(points: np.ndarray, gt: np.ndarray, pairs: int = 500) -> np.ndarray:
    """The protocol's per-vertex errors over its random pairs, concatenated."""
    pred = [cKDTree(p) for p in points]
    trees = [cKDTree(g) for g in gt]
    out = []
    for a, b in draw_pairs(len(gt), pairs):
        _, k = atlas_transfer(pred[a], gt[a], points[b], trees[b])
        out.append(np.linalg.norm(gt[b][k] - gt[b], axis=1))
    return np.concatenate(out)


def frame_gross(points: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(T,) each frame's share of ground-truth vertices whose match in the
    middle frame (through the atlas, as the protocol matches) is gross."""
    middle = len(gt) // 2
    pred = [cKDTree(p) for p in points]
    tree = cKDTree(gt[middle])
    out = np.empty(len(gt))
    for t in range(len(gt)):
        _, k = atlas_transfer(pred[t], gt[t], points[middle], tree)
        out[t] = (np.linalg.norm(gt[middle][k] - gt[middle], axis=1) > GROSS_ERROR).mean()
    return out


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Probability that a positive scores above a negative (nan without both)."""
    pos, neg = score[label], score[~label]
    if not len(pos) or not len(neg):
        return float("nan")
    return float((pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("sequence")
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--variant", default="plain", choices=["plain", "rotated", "noisy"])
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a QualitySettings field")
    args = parser.parse_args()
    overrides = {k: (int(v) if k == "seam_neighbours" else float(v))
                 for k, v in (s.split("=", 1) for s in args.set)}
    settings = QualitySettings(**overrides)
    gt, _ = ground_truth(args.sequence, args.variant, dtype=np.float64)
    scores, labels = [], []
    print(f"{'run':<24}{'AUC':>7}{'gross %':>9}{'verdict':>9}{'worst':>7}  "
          f"frames flagged / frames with > 1% gross against the middle frame")
    for folder in args.folders:
        with np.load(folder / "reconstruction.npz") as rec:
            points, patch = rec["points"].astype(np.float64), rec["patch"]
        with np.load(folder / "input.npz") as inp:
            clouds = [inp[f"points_{k}"] for k in range(len(points))]
        report, _, _ = assess(points, patch, clouds, settings=settings)
        err = protocol_errors(points, gt)
        gross = frame_gross(points, gt)
        strain = np.array([f["strain"] for f in report.frames])
        scores.append(strain)
        labels.append(gross > 0.01)
        flagged = [t for t in range(len(points)) if strain[t] >= settings.frame_check]
        bad = [t for t in range(len(points)) if gross[t] > 0.01]
        print(f"{folder.name:<24}{pck_auc(err):7.2f}{(err > GROSS_ERROR).mean() * 100:9.2f}"
              f"{report.verdict:>9}{report.strain:7.3f}  {flagged} / {bad}")
    s, lab = np.concatenate(scores), np.concatenate(labels)
    print(f"frames: {lab.sum()} of {len(lab)} broken; ROC AUC of the strain {roc_auc(s, lab):.3f}")
    for name, level in (("check", settings.frame_check), ("poor", settings.frame_poor)):
        flag = s >= level
        print(f"  {name} ({level}): flags {flag.sum()}, of them broken {(flag & lab).sum()}; "
              f"broken missed {(~flag & lab).sum()}")


if __name__ == "__main__":
    main()
