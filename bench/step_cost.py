"""Cost of one optimisation step of the solver, for configurations side by side.

Each configuration gets its own Trainer on the same point clouds (10,000
area-uniform points per frame of a ../shared/data sequence), is put at the
stage where the window covers the whole sequence, and is warmed up so its
atlas lies near the surface (the k-d tree lookups cost more far from it).
Then rounds of steps are timed, the configurations taking turns, so the
machine's noise falls on all of them alike. Prints ms per step (median over
the rounds) and the ratio to the first configuration. Unresolved, the fast
preset's window ends at 75%, where its late phase (750 atlas points a frame)
begins, so by default the steps timed are late ones; `--at 0.5` times an
early step of the full window.

    python bench/step_cost.py walking_cat base: bf16:precision=bfloat16
    python bench/step_cost.py walking_cat --threads 1 base: all:metric_points=0
    python bench/step_cost.py walking_cat --from-start --warmup 1300 base: \
        skip:skip_dead_encoder=true
    python bench/step_cost.py walking_cat --profile base:      # where a step's time goes
    python bench/step_cost.py walking_cat --at 0.8 --profile base:   # a late-phase step

--profile runs one more round of each configuration under cProfile and prints
the functions with the most time of their own (torch's operators, Python),
as shares of that round. The k-d tree queries run in a thread pool, and show
as the step's wait for it (the lock's `acquire`).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import prepare

if TYPE_CHECKING:
    from solver.optimize import Trainer


def parse_variant(text: str) -> tuple[str, dict[str, str]]:
    """'label:key=value,key=value' -> (label, overrides). A part without '='
    continues the previous value (lr_drops=0.9,0.95)."""
    label, _, rest = text.partition(":")
    overrides: dict[str, str] = {}
    key = None
    for part in filter(None, rest.split(",")):
        if "=" in part:
            key, value = part.split("=", 1)
            overrides[key] = value
        elif key is None:
            raise SystemExit(f"{text!r}: {part!r} is not key=value")
        else:
            overrides[key] += "," + part
    return label, overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("sequence", help="its name in ../shared/data")
    parser.add_argument("variants", nargs="+", metavar="LABEL:KEY=VALUE,...",
                        help="configurations of the fast preset (an empty override list: "
                             "the preset itself)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1000, help="steps before timing")
    parser.add_argument("--steps", type=int, default=100, help="steps per timed round")
    parser.add_argument("--rounds", type=int, default=3)
    start = parser.add_mutually_exclusive_group()
    start.add_argument("--from-start", action="store_true",
                        help="warm up from step 0, not from where the window covers the "
                             "sequence (the PointNet head dies within the first ~1,000 "
                             "steps: for skip_dead_encoder, warm up past that)")
    start.add_argument("--at", type=float,
                        help="start at this fraction of the iterations (default: where the "
                             "window covers the sequence); past late_from the steps are the "
                             "late phase's")
    parser.add_argument("--profile", action="store_true",
                        help="then profile one more round of each configuration")
    args = parser.parse_args()

    import torch

    from solver.config import make_config
    from solver.optimize import Trainer, normalise_frames

    torch.set_num_threads(args.threads)
    _, clouds = prepare(args.sequence, "plain", None, seed=0)
    frames, _, _ = normalise_frames(clouds)
    trainers = {}
    for text in args.variants:
        label, overrides = parse_variant(text)
        config = make_config("our", "fast", {**overrides})
        trainer = Trainer(frames, config, torch.device("cpu"))
        # From --at, or where the window covers the whole sequence; warmed up near
        # the surface.
        if args.at is not None:
            trainer.state.iteration = int(args.at * config.schedule.iterations)
        elif not args.from_start:
            trainer.state.iteration = int(config.progressive.end * config.schedule.iterations)
        started = time.monotonic()
        for _ in range(args.warmup):
            trainer.step()
        print(f"{label}: warmed up in {time.monotonic() - started:.0f} s, encoder skipped "
              f"from step {trainer.state.encoder_constant_from}", file=sys.stderr)
        trainers[label] = trainer

    times: dict[str, list[float]] = {label: [] for label in trainers}
    for _ in range(args.rounds):
        for label, trainer in trainers.items():
            started = time.perf_counter()
            for _ in range(args.steps):
                trainer.step()
            times[label].append((time.perf_counter() - started) / args.steps * 1e3)

    first = float(np.median(next(iter(times.values()))))
    print(f"{'config':<12} {'ms/step':>8} {'ratio':>6}   rounds (ms/step)")
    for label, values in times.items():
        median = float(np.median(values))
        rounds = " ".join(f"{v:.1f}" for v in values)
        print(f"{label:<12} {median:8.1f} {median / first:6.2f}   {rounds}")
    if args.profile:
        for label, trainer in trainers.items():
            print_profile(label, trainer, args.steps)


def print_profile(label: str, trainer: Trainer, steps: int, top: int = 12) -> None:
    """Profile `steps` steps of `trainer`; print the `top` functions by own time."""
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(steps):
        trainer.step()
    profiler.disable()
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    rows = sorted(stats.stats.items(), key=lambda item: item[1][2], reverse=True)[:top]
    print(f"\n{label}: {total / steps * 1e3:.1f} ms a step under the profiler; own time")
    for (filename, line, name), (_, calls, own, _, _) in rows:
        where = name if filename == "~" else f"{Path(filename).name}:{line}({name})"
        print(f"  {own / total:6.1%}  {own / steps * 1e3:6.2f} ms  {calls // steps:>5}x  {where}")


if __name__ == "__main__":
    main()
