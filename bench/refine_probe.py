"""Refine a kept reconstruction again with other settings, and score both.

Reads a folder kept by `bench/accuracy.py --keep` (its surface.npz, input.npz,
reconstruction.npz and report.json), runs `solver.refine.refine_surface` on
the unrefined grid (surface_unrefined.npz where the run refined, else
surface.npz) and prints the docs/evaluation.md scores of the run's own result
(reconstruction.npz: refined where the run refined), the starting grid and the
refined grid at the same (patch, u, v).

With `--start oracle` the refinement starts from the ground truth instead: each
grid vertex held at its mean material point over the frames (bench/slide_probe.py),
so the table says whether the energy keeps a slide-free surface where it is
(how far its minimum lies from the truth) or pulls it away.

    python bench/accuracy.py walking_cat --keep /tmp/rec
    python bench/refine_probe.py /tmp/rec walking_cat --set iterations=600
    python bench/refine_probe.py /tmp/rec walking_cat --start oracle
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import ground_truth
from solver.correspondence import sample_frames
from solver.evaluation import (
    atlas_transfer,
    draw_pairs,
    evaluate_atlas,
    pck_auc,
)
from solver.refine import RefineSettings, refine_surface


def gap_auc(points: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    """AUC of the protocol's pairs with |A - B| <= 5, 6-15 and > 15."""
    from scipy.spatial import cKDTree

    pred = [cKDTree(p) for p in points]
    trees = [cKDTree(g) for g in gt]
    bins: dict[int, list[np.ndarray]] = {0: [], 1: [], 2: []}
    for a, b in draw_pairs(len(gt), 500, 0):
        _, k = atlas_transfer(pred[a], gt[a], points[b], trees[b])
        gap = abs(int(a) - int(b))
        bins[0 if gap <= 5 else 1 if gap <= 15 else 2].append(
            np.linalg.norm(gt[b][k] - gt[b], axis=1))
    return tuple(pck_auc(np.concatenate(v)) if v else float("nan") for v in bins.values())


def print_scores(rows: list[tuple[str, np.ndarray]], gt: np.ndarray, title: str) -> None:
    """One line of protocol scores (sL2, rank, AUC, CD, AUC by frame gap) per
    (name, points (T, N, 3)) against gt (T, V, 3)."""
    print(f"{'sample':<10}{'sL2':>8}{'rank':>7}{'AUC':>8}{'CD':>7}"
          f"{'gap<=5':>8}{'6-15':>7}{'>15':>7}   {title}")
    for name, points in rows:
        s = evaluate_atlas(points, gt)
        gaps = " ".join(f"{g:6.2f}" for g in gap_auc(points, gt))
        print(f"{name:<10}{s.sL2:8.2f}{s.rank:7.2f}{s.AUC:8.2f}{s.CD:7.3f}  {gaps}")


def slide_free(grid: np.ndarray, patch_ok: np.ndarray, gt: np.ndarray,
               faces: np.ndarray) -> np.ndarray:
    """(T, P, R, R, 3) grid -> the same grid with every kept vertex moved onto the
    ground truth (gt (T, V, 3), faces (F, 3)) at its mean material point over
    the frames: no fit error and no slide."""
    from bench.slide_probe import carry

    vertices = grid[:, patch_ok].astype(np.float64).reshape(len(grid), -1, 3)
    first = np.broadcast_to(gt[0], gt.shape)
    material = carry(vertices, gt, first, faces).mean(axis=0, keepdims=True)
    held = carry(np.repeat(material, len(grid), axis=0), first, gt, faces)
    out = grid.copy()
    out[:, patch_ok] = held.reshape(grid[:, patch_ok].shape).astype(grid.dtype)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("output", type=Path)
    parser.add_argument("sequence")
    parser.add_argument("--variant", default="plain", choices=["plain", "rotated", "noisy"])
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a RefineSettings field (repeatable)")
    parser.add_argument("--start", default="atlas", choices=["atlas", "oracle"],
                        help="refine the run's unrefined grid, or the slide-free truth")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    kinds = {f.name: type(f.default) for f in fields(RefineSettings)}
    overrides = {k: kinds[k](v) for k, v in (kv.split("=", 1) for kv in args.set)}
    settings = RefineSettings(**overrides)

    gt, faces = ground_truth(args.sequence, args.variant)
    report = json.loads((args.output / "report.json").read_text())
    unrefined = args.output / "surface_unrefined.npz"
    with np.load(unrefined if unrefined.exists() else args.output / "surface.npz") as s:
        grid, patch_ok = s["grid"], s["patch_ok"]
    with np.load(args.output / "input.npz") as d:
        clouds = [d[f"points_{k}"] for k in range(len(d.files))]
    with np.load(args.output / "reconstruction.npz") as rec:
        kept_points, uv, patch = rec["points"], rec["uv"], rec["patch"]
    if args.start == "oracle":
        grid = slide_free(grid, patch_ok, gt.astype(np.float64), faces)

    started = time.monotonic()
    result = refine_surface(grid, clouds, patch_ok, report["normalisation"]["scale"], settings,
                            seed=report["seed"],
                            on_log=lambda i, losses, s: print(
                                f"[{s:6.1f}s] {i} " + " ".join(
                                    f"{k}={v:.3e}" for k, v in losses.items()),
                                file=sys.stderr))
    wall = time.monotonic() - started
    rows = [("kept", kept_points), (args.start, sample_frames(grid, patch, uv)),
            ("refined", sample_frames(result.grid, patch, uv))]
    print_scores(rows, gt, str(settings))
    print(f"refinement {wall:.1f} s")


if __name__ == "__main__":
    main()
