"""How often the solver breaks, whether the quality report says so, and what recovery mends.

For N seeds of one sequence and variant: each seed's run scored with the
protocol of docs/evaluation.md (sL2, AUC, gross matches: errors above sqrt(0.02))
and judged by its quality report (solver.quality), then, where the report
says poor, recovery: the pipeline's next attempts (solver.pipelines.attempts.attempt_seed,
the same seeds `run_reconstruction` trains with recovery_attempts > 0), the
best by the report kept. Rows are printed before and after recovery, then a
summary: min / median / mean AUC, broken runs (> 1% gross), runs flagged,
flagged and broken. The column "atlas" is the first attempt's AUC before
refinement (its surface_unrefined.npz), the other columns the result's. A
run is trained with recovery_attempts=0 so that the table can show both
sides without training the first attempt twice; what it keeps is what the
pipeline keeps.

    python bench/robustness.py walking_cat --seeds 8 --threads 1 --parallel 2 --keep /tmp/rob
    python bench/robustness.py walking_cat --variant rotated --seeds 4
    python bench/robustness.py walking_cat --kept '/tmp/r/cat{seed}'   # score kept runs

Each run lives in KEEP/{sequence}-{variant}-s{seed}-a{attempt}; an existing
folder with a reconstruction is scored, not trained again.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import prepare
from solver.config import make_config
from solver.evaluation import GROSS_ERROR, pck_auc
from solver.pipelines.attempts import attempt_seed
from solver.quality import QualitySettings, assess

BROKEN = 0.01  # a run with more gross matches than this is broken


def judge(folder: Path, settings: QualitySettings) -> tuple[str, float]:
    """The quality report's verdict and score of the trained atlas (what
    recovery decides by), recomputed from the folder with today's report."""
    from solver.correspondence import sample_frames

    with np.load(folder / "reconstruction.npz") as rec:
        points, patch, uv = rec["points"], rec["patch"], rec["uv"]
    unrefined = folder / "surface_unrefined.npz"
    if unrefined.exists():  # the atlas before refinement, as the pipeline judges it
        with np.load(unrefined) as s:
            points = sample_frames(s["grid"], patch, uv)
    with np.load(folder / "input.npz") as inp:
        clouds = [inp[f"points_{k}"] for k in range(len(points))]
    quality, _, _ = assess(points, patch, clouds, settings=settings)
    return quality.verdict, quality.score


def score(folder: Path, gt: np.ndarray) -> dict:
    """The run's result scored (refined where the run refined), and its trained
    atlas before refinement as "atlas_sL2" / "atlas_AUC" (nan where it did not refine)."""
    from bench.quality_probe import protocol_errors
    from solver.correspondence import sample_frames

    with np.load(folder / "reconstruction.npz") as rec:
        points, patch, uv = rec["points"].astype(np.float64), rec["patch"], rec["uv"]
    err = protocol_errors(points, gt)
    atlas = np.full(1, np.nan)
    unrefined = folder / "surface_unrefined.npz"
    if unrefined.exists():
        with np.load(unrefined) as s:
            atlas = protocol_errors(sample_frames(s["grid"], patch, uv).astype(np.float64), gt)
    report = json.loads((folder / "report.json").read_text())
    return {"sL2": float(err.mean() * 1e3), "AUC": pck_auc(err),
            "gross": float((err > GROSS_ERROR).mean()), "wall_s": report["wall_s"],
            "atlas_sL2": float(atlas.mean() * 1e3),
            "atlas_AUC": pck_auc(atlas) if unrefined.exists() else float("nan")}


def train(args: argparse.Namespace, seed: int, attempt: int) -> Path:
    folder = args.keep / f"{args.sequence}-{args.variant}-s{seed}-a{attempt}"
    if (folder / "reconstruction.npz").exists():
        return folder
    cmd = [sys.executable, str(Path(__file__).with_name("accuracy.py")), args.sequence,
           "--variants", args.variant, "--preset", args.preset, "--seed", str(seed),
           "--solver-seed", str(attempt_seed(seed, attempt)), "--threads", str(args.threads),
           "--keep", str(folder), "--set", "quality.recovery_attempts=0"]
    result = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if result.returncode != 0:
        raise SystemExit(f"seed {seed} attempt {attempt} failed:\n{result.stderr[-2000:]}")
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("sequence")
    parser.add_argument("--variant", default="plain", choices=["plain", "rotated", "noisy"])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--parallel", type=int, default=1, help="runs at once")
    parser.add_argument("--keep", type=Path, default=Path("/tmp/tcsr-robustness"))
    parser.add_argument("--kept", help="score these folders instead of training attempt 0, "
                                       "e.g. '/tmp/r/cat{seed}'")
    parser.add_argument("--no-recovery", action="store_true")
    args = parser.parse_args()
    config = make_config("our", args.preset)
    settings = QualitySettings(frame_check=config.quality.strain_check,
                               frame_poor=config.quality.strain_poor)
    attempts = 0 if args.no_recovery else config.quality.recovery_attempts
    gt, _ = prepare(args.sequence, args.variant, None, 0)
    gt = gt.astype(np.float64)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))

    def first(seed: int) -> Path:
        return Path(args.kept.format(seed=seed)) if args.kept else train(args, seed, 0)

    def recover(seed: int) -> list[tuple[Path, str, float]]:
        tried = [(first(seed), *judge(first(seed), settings))]
        while tried[-1][1] == "poor" and len(tried) <= attempts:
            folder = train(args, seed, len(tried))
            tried.append((folder, *judge(folder, settings)))
        return tried

    with ThreadPoolExecutor(max(1, args.parallel)) as pool:
        runs = dict(zip(seeds, pool.map(recover, seeds), strict=True))

    rows = []
    print(f"{args.sequence} {args.variant}, preset {args.preset}, recovery_attempts {attempts}")
    head = (f"{'seed':>4} | {'atlas':>6} {'sL2':>6} {'AUC':>6} {'gross%':>6} {'verdict':>7}"
            f" {'strain':>6}"
            f" | {'tries':>5} {'sL2':>6} {'AUC':>6} {'gross%':>6} {'verdict':>7} | {'wall s':>6}")
    print(head)
    print("-" * len(head))
    for seed, tried in runs.items():
        before = score(tried[0][0], gt)
        best = min(tried, key=lambda t: t[2])
        after = score(best[0], gt) if best is not tried[0] else before
        wall = sum(score(t[0], gt)["wall_s"] for t in tried)
        rows.append({"seed": seed, "before": {**before, "verdict": tried[0][1],
                                              "strain": tried[0][2]},
                     "after": {**after, "verdict": best[1], "strain": best[2]},
                     "attempts": len(tried), "wall_s": wall})
        print(f"{seed:>4} | {before['atlas_AUC']:6.2f} {before['sL2']:6.2f} {before['AUC']:6.2f}"
              f" {before['gross'] * 100:6.2f}"
              f" {tried[0][1]:>7} {tried[0][2]:6.3f} | {len(tried):>5} {after['sL2']:6.2f}"
              f" {after['AUC']:6.2f} {after['gross'] * 100:6.2f} {best[1]:>7} | {wall:6.0f}")
    for side in ("before", "after"):
        auc = np.array([r[side]["AUC"] for r in rows])
        broken = np.array([r[side]["gross"] > BROKEN for r in rows])
        flagged = np.array([r[side]["verdict"] == "poor" for r in rows])
        atlas = np.array([r[side]["atlas_AUC"] for r in rows])
        print(f"{side:>6}: AUC min {auc.min():.2f} median {np.median(auc):.2f} mean "
              f"{auc.mean():.2f} (atlas mean {atlas.mean():.2f}); broken {broken.sum()} of "
              f"{len(rows)}; flagged poor "
              f"{flagged.sum()}; flagged and broken {(flagged & broken).sum()}; flagged, "
              f"not broken {(flagged & ~broken).sum()}")
    out = args.keep / f"{args.sequence}-{args.variant}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
