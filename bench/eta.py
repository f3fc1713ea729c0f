"""How honest the run's time estimate is, from its first minute to its end.

    .venv/bin/python bench/eta.py walking_cat [--threads 2] [--set key=value ...]

Runs the `fast` preset on a ../shared/data sequence (10,000 points a frame,
as bench/accuracy.py) and records every progress report's eta_s. Prints, at
moments of the run, the estimated total (elapsed + eta_s) against the run's
real optimisation-and-refinement time, for the solver's estimate
(solver.eta: the last minute's step cost, late steps priced apart) and for
the average rate since the start that it replaced. Then the measured cost of
a step in each phase, which checks solver.eta.LATE_STEP_COST.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import prepare


def main() -> int:
    import torch

    from solver.config import make_config
    from solver.pipelines.atlas import refine_seconds_prior
    from solver.run import Progress, run_reconstruction

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--keep", default=None, help="keep the run folder here")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    overrides = dict(kv.split("=", 1) for kv in args.set)
    config = make_config("our", "fast", {"seed": args.seed, "quality.recovery_attempts": 0,
                                         **overrides})
    _, clouds = prepare(args.sequence, "plain", None, args.seed)
    records: list[tuple[float, str, int, float | None]] = []
    started = time.monotonic()

    def progress(p: Progress) -> None:
        records.append((time.monotonic() - started, p.stage, p.iteration, p.eta_s))

    with tempfile.TemporaryDirectory() as scratch:
        report = run_reconstruction(clouds, config, args.keep or scratch, progress=progress)
    steps = report["iterations"]
    refine = report["refinement"] or {}
    end = next(t for t, stage, *_ in records if stage in ("sampling", "writing"))
    opt = [(t, it, eta) for t, stage, it, eta in records
           if stage == "optimising" and eta is not None]
    refine_prior = refine_seconds_prior(config, len(clouds))
    t0, it0 = opt[0][0], opt[0][1]  # the average rate is timed from the first report
    moments = [30, 60, 120] + [f * end for f in (0.25, 0.5, 0.75, 0.9)]
    print(f"{args.sequence}, {steps} steps, {torch.get_num_threads()} threads: optimisation "
          f"and refinement took {end:.0f} s (refinement {refine.get('wall_s', 0):.0f} s)")
    print(f"{'at s':>7} {'step':>7} {'estimated total s':>18} {'x real':>7} "
          f"{'average-rate total s':>21} {'x real':>7}")
    for moment in moments:
        t, it, eta = min(opt, key=lambda r: abs(r[0] - moment))
        average = (t - t0) / max(it - it0, 1) * (steps - it) + refine_prior
        print(f"{t:7.0f} {it:7d} {t + eta:18.0f} {(t + eta) / end:7.2f} "
              f"{t + average:21.0f} {(t + average) / end:7.2f}")
    history = report["history"]
    its = np.array([h["iteration"] for h in history])
    secs = np.array([h["elapsed_s"] for h in history])
    cost = np.diff(secs) / np.diff(its)
    mid = its[1:]
    late_from = int(config.sampling.late_from * steps)
    skip = report["encoder_constant_from"] or 0
    phases = {"encoder on": mid <= skip,
              "early": (mid > skip) & (mid <= late_from),
              "late": mid > late_from}
    early = float(np.median(cost[phases["early"]])) if phases["early"].any() else float("nan")
    print(f"{'phase':<12} {'ms/step (median)':>17} {'x early':>8}")
    for name, mask in phases.items():
        if mask.any():
            ms = float(np.median(cost[mask]))
            print(f"{name:<12} {1000 * ms:17.1f} {ms / early:8.2f}")
    extra = config.sampling.late_atlas_points / config.sampling.atlas_points - 1
    late = float(np.median(cost[phases["late"]]))
    print(f"late step cost per unit of (late/atlas points - 1): {(late / early - 1) / extra:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
