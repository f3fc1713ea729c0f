"""CC's accuracy against its steps on a real sequence (solver.baselines.cc).

    .venv/bin/python bench/cc_curve.py walking_cat --steps 6000 --every 1000 \
        [--set sampling.points_per_frame=500 cc_window=2 pairs_per_step=8] [--threads 1]

Trains CC on the sequence's 10,000-point clouds (bench/accuracy.py's `prepare`)
and, every --every steps, prints one row: the last step's losses, the spread of
the frame codes (their standard deviation over frames, averaged over the code:
near 0, the net cannot tell frames apart), the mean displacement of frame 0's
points towards the middle frame, and the protocol's sL2 and AUC on --pairs
pairs. The identity (no motion) is printed first, the floor to beat.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import prepare


def parse_sets(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = value
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence")
    ap.add_argument("--variant", default="plain", choices=["plain", "rotated", "noisy"])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="CC parameters (solver.config)")
    args = ap.parse_args()

    import torch

    from solver.baselines.cc import CCTrainer
    from solver.config import make_config
    from solver.evaluation import evaluate_matches

    torch.set_num_threads(args.threads)
    gt, clouds = prepare(args.sequence, args.variant, None, args.seed)
    config = make_config("cc", overrides={"seed": args.seed, "schedule.iterations": args.steps,
                                          **parse_sets(args.set)})
    trainer = CCTrainer(clouds, config, torch.device("cpu"))
    still = evaluate_matches(lambda a, b, p: p, gt, n_pairs=args.pairs, seed=args.seed)
    print(f"{args.sequence} ({args.variant}), CC {args.steps} steps, seed {args.seed}, "
          f"{args.threads} threads; identity: sL2 {still.sL2:.2f}, AUC {still.AUC:.2f}")
    print(f"{'step':>6} {'s':>6} {'chamfer':>8} {'cycle':>8} {'code std':>9} "
          f"{'disp':>7} {'sL2':>7} {'AUC':>6}")
    started = time.monotonic()
    middle = len(clouds) // 2
    probe = clouds[0][:2000]
    while trainer.iteration < args.steps:
        for _ in range(min(args.every, args.steps - trainer.iteration)):
            losses = trainer.step()
        trainer._codes = None  # the codes of the current weights
        spread = float(trainer.codes().std(dim=0).mean())
        moved = np.linalg.norm(trainer.deform(0, middle, probe) - probe, axis=1).mean()
        s = evaluate_matches(trainer.match, gt, n_pairs=args.pairs, seed=args.seed)
        print(f"{trainer.iteration:6d} {time.monotonic() - started:6.0f} "
              f"{losses['chamfer']:8.5f} {losses['cycle']:8.5f} {spread:9.4f} "
              f"{moved:7.4f} {s.sL2:7.2f} {s.AUC:6.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
