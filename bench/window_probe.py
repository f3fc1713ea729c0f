"""The first steps of a run, scored along the way: does the chain break early?

A reconstruction whose frames stop agreeing usually breaks early: between two
neighbouring frames of the initial window, or while the window widens (the
crane's bad seeds, docs/limitations.md). This drives a
`Trainer` exactly as `solver.run.run_reconstruction` does (same preparation,
same seed, so the same trajectory) for the first `--steps` steps, and every
`--every` steps scores each pair of neighbouring frames inside the window with
the docs/evaluation.md protocol (AUC of the pair's vertex matches), and with
`--from-middle` each frame of the window against the middle one. Scoring does not
touch the training's random streams.

    python bench/window_probe.py ama_crane --steps 1500 --every 500 --threads 1
    python bench/window_probe.py ama_crane --seed 1 --set losses.alpha_jump=1
    python bench/window_probe.py walking_cat --seed 1 --steps 3000 --every 250 --from-middle
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import prepare
from solver.evaluation import GROSS_ERROR, atlas_transfer, pck_auc


class PairScorer:
    """Scores frame pairs of one scoring sample with the docs/evaluation.md protocol.

    points: (T, M, 3) the scoring sample; gt: (T, V, 3), both normalised;
    gt_trees: k-d trees of gt where the caller keeps them across samples. The
    sample's trees are built once per frame, on first use."""

    def __init__(self, points: np.ndarray, gt: np.ndarray,
                 gt_trees: list[cKDTree] | None = None) -> None:
        self.points, self.gt = points, gt
        self.gt_trees = gt_trees if gt_trees is not None else [cKDTree(g) for g in gt]
        self._trees: dict[int, cKDTree] = {}

    def __call__(self, a: int, b: int) -> tuple[float, float]:
        """(AUC, gross share) of the vertex matches from frame a to frame b."""
        if a not in self._trees:
            self._trees[a] = cKDTree(self.points[a])
        _, k = atlas_transfer(self._trees[a], self.gt[a], self.points[b], self.gt_trees[b])
        err = np.linalg.norm(self.gt[b][k] - self.gt[b], axis=1)
        return pck_auc(err), float(np.mean(err > GROSS_ERROR))


def neighbour_scores(points: np.ndarray, gt: np.ndarray, lo: int, hi: int,
                     scorer: PairScorer | None = None) -> list[tuple[int, float, float]]:
    """(k, AUC, gross share) of each pair (k, k + 1) with lo <= k < k + 1 < hi.

    points: (T, M, 3) the scoring sample; gt: (T, V, 3), both normalised;
    scorer: a PairScorer of the same points and gt, to share its trees."""
    scorer = scorer or PairScorer(points, gt)
    return [(a, *scorer(a, a + 1)) for a in range(lo, hi - 1)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("sequence", help="its name in ../shared/data")
    parser.add_argument("--variant", default="plain", choices=["plain", "rotated", "noisy"])
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=1500, help="stop after this many steps")
    parser.add_argument("--every", type=int, default=500, help="score every this many steps")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--from-middle", action="store_true",
                        help="also score (middle frame, k) for every frame k of the window: "
                             "a slide or swap that builds up over several frames shows there")
    args = parser.parse_args()

    import torch

    from solver.config import make_config
    from solver.optimize import Trainer
    from solver.pipelines.prepare import prepare_training
    from solver.reconstruction import Reconstruction
    from solver.sequence import validate_frames

    if args.threads:
        torch.set_num_threads(args.threads)
    overrides = dict(kv.split("=", 1) for kv in args.set)
    config = make_config("our", args.preset, {"seed": args.seed, **overrides})
    gt, clouds = prepare(args.sequence, args.variant, None, args.seed)
    run = prepare_training(validate_frames(clouds), config)
    trainer = Trainer(run.normalised, run.config, run.device)
    print(f"{args.sequence} seed {args.seed}: {run.config.schedule.iterations} steps in the "
          f"full run; "
          f"overrides {overrides or 'none'}")
    gt_trees = [cKDTree(g) for g in gt]
    started = time.monotonic()
    while trainer.state.iteration < min(args.steps, run.config.schedule.iterations):
        trainer.step()
        it = trainer.state.iteration
        if it % args.every and it != args.steps:
            continue
        lo, hi = trainer.sampler.window(it / run.config.schedule.iterations)
        recon = Reconstruction(trainer.model, run.normalised, run.centre, run.scale,
                               run.config, run.device, run.rotations, run.translations)
        points, _, _ = recon.scoring_sample(recon.patch_ok())
        trainer.model.train()
        scorer = PairScorer(points, gt, gt_trees)
        scores = neighbour_scores(points, gt, lo, hi, scorer)
        worst = min(scores, key=lambda s: s[1])
        aucs = [s[1] for s in scores]
        print(f"step {it:6d} ({time.monotonic() - started:6.0f} s)  window {lo}-{hi - 1}  "
              f"neighbours AUC min {worst[1]:.2f} ({worst[0]}-{worst[0] + 1}, gross "
              f"{worst[2] * 100:.1f}%)  median {np.median(aucs):.2f}", flush=True)
        if hi - lo <= 12:
            print("    " + "  ".join(f"{k}-{k + 1}: {a:.1f}" for k, a, _ in scores), flush=True)
        if args.from_middle:
            middle = len(gt) // 2
            chain = [(k, *scorer(middle, k)) for k in range(lo, hi) if k != middle]
            print(f"    from {middle}: " + "  ".join(
                f"{k}: {a:.1f}" + (f" ({g * 100:.0f}%)" if g >= 0.005 else "")
                for k, a, g in chain), flush=True)


if __name__ == "__main__":
    main()
