"""Accuracy and speed of the solver on the real sequences (docs/evaluation.md).

For each (sequence, variant, method) row: sample 10,000 area-uniform points
per frame from the normalised ground truth, reconstruct, score, and print sL2,
rank, AUC, CD, wall time and peak memory. Each row runs in its own process so
its peak memory is its own.

    python bench/accuracy.py walking_cat --methods our atlasnet
    python bench/accuracy.py walking_cat --variant rotated --set losses.alpha_rigid=0
    python bench/accuracy.py ama_crane --frames 0:175
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def rotated(vertices: np.ndarray, max_degrees: float = 180.0) -> np.ndarray:
    """The ANIMr variant: frame t turned by t/(T-1) * max_degrees about the
    vertical (y) axis, around the first frame's centroid. (T, V, 3) normalised."""
    out = np.empty_like(vertices)
    n = len(vertices)
    for t, frame in enumerate(vertices):
        a = np.deg2rad(max_degrees) * t / max(n - 1, 1)
        rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        out[t] = frame @ rot.T
    return out


def ground_truth(sequence: str, variant: str = "plain", frames: str | None = None,
                 dtype: type = np.float32) -> tuple[np.ndarray, np.ndarray]:
    """A sequence of ../shared/data: its vertices (T, V, 3) normalised as in
    docs/evaluation.md, in dtype, turned for the rotated variant, and its faces."""
    from solver.evaluation import normalise_vertices

    path = DATA / f"{sequence}.npz"
    if not path.exists():
        raise SystemExit(f"{path} not found: the shared mesh sequences are needed")
    with np.load(path) as d:
        vertices, faces = d["vertices"], d["faces"]
    if frames:
        lo, hi = (int(x) if x else None for x in frames.split(":"))
        vertices = vertices[lo:hi]
    gt = normalise_vertices(vertices).astype(dtype)
    if variant == "rotated":
        gt = rotated(gt)
    return gt, faces


def prepare(sequence: str, variant: str, frames: str | None, seed: int):
    """Normalised GT vertices (T, V, 3) and the input point clouds."""
    from solver.sequence import sample_mesh_sequence

    gt, faces = ground_truth(sequence, variant, frames)
    clouds = sample_mesh_sequence(gt, faces, 10_000, seed=seed)
    if variant == "noisy":
        rng = np.random.default_rng(seed + 7)
        clouds = [(c + rng.normal(0, 0.025, c.shape)).astype(np.float32) for c in clouds]
    return gt, clouds


def run_row(args: argparse.Namespace) -> dict:
    """One (sequence, variant, method) row, in this process."""
    import torch

    from solver.config import make_config
    from solver.evaluation import evaluate_atlas
    from solver.run import run_reconstruction

    if args.threads:
        torch.set_num_threads(args.threads)
    overrides = dict(kv.split("=", 1) for kv in args.set)
    if args.iterations:
        overrides["iterations"] = args.iterations
    solver_seed = args.seed if args.solver_seed is None else args.solver_seed
    config = make_config(args.method, args.preset, {"seed": solver_seed, **overrides})
    gt, clouds = prepare(args.sequence, args.variant, args.frames, args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp)
        started = time.monotonic()
        def show(p) -> None:
            if p.stage != "optimising" or p.iteration % 250 == 0:
                losses = " ".join(f"{k}={v:.2e}" for k, v in p.losses.items())
                print(f"[{p.elapsed_s:7.1f}s] {p.stage} {p.iteration}/{p.total} {losses}",
                      file=sys.stderr, flush=True)

        report = run_reconstruction(clouds, config, out, progress=show)
        wall = time.monotonic() - started
        with np.load(out / "reconstruction.npz") as rec:
            points = rec["points"]
    scores = evaluate_atlas(points, gt)
    return {
        "sequence": args.sequence,
        "variant": args.variant,
        "method": args.method,
        "preset": args.preset,
        "overrides": overrides,
        **scores.as_dict(),
        "wall_s": wall,
        "optimisation_s": report["optimisation_s"],
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "schedule.iterations": report["iterations"],
    }


def print_table(rows: list[dict]) -> None:
    head = f"{'sequence':<14}{'variant':<9}{'method':<10}{'extra':<28}"
    head += f"{'sL2':>8}{'rank':>7}{'AUC':>8}{'CD':>7}{'wall s':>8}{'peak MB':>9}"
    print(head)
    print("-" * len(head))
    for r in rows:
        extra = ",".join(f"{k}={v}" for k, v in r["overrides"].items())[:27]
        cd = f"{r['CD']:7.3f}" if r["CD"] is not None else "      -"
        print(
            f"{r['sequence']:<14}{r['variant']:<9}{r['method']:<10}{extra:<28}"
            f"{r['sL2']:8.2f}{r['rank']:7.2f}{r['AUC']:8.2f}{cd}{r['wall_s']:8.0f}"
            f"{r['peak_mb']:9.0f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("sequences", nargs="+", help="names in ../shared/data")
    parser.add_argument("--methods", nargs="+", default=["our"])
    parser.add_argument("--variants", nargs="+", default=["plain"],
                        choices=["plain", "rotated", "noisy"])
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--iterations", type=int)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solver-seed", type=int,
                        help="the solver's seed, when not --seed (which also draws the clouds)")
    parser.add_argument("--frames", help="slice of frames, e.g. 0:50")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a solver parameter (repeatable)")
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--keep", help="keep the output folder here (single row only)")
    parser.add_argument("--json", help="also write the rows to this JSON file")
    parser.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--sequence", help=argparse.SUPPRESS)
    parser.add_argument("--method", help=argparse.SUPPRESS)
    parser.add_argument("--variant", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.single:
        print("ROW " + json.dumps(run_row(args)), flush=True)
        return
    rows = []
    for sequence in args.sequences:
        for variant in args.variants:
            for method in args.methods:
                cmd = [sys.executable, __file__, sequence, "--single", "--sequence", sequence,
                       "--method", method, "--variant", variant, "--preset", args.preset,
                       "--seed", str(args.seed), "--threads", str(args.threads)]
                if args.iterations:
                    cmd += ["--iterations", str(args.iterations)]
                if args.solver_seed is not None:
                    cmd += ["--solver-seed", str(args.solver_seed)]
                if args.frames:
                    cmd += ["--frames", args.frames]
                if args.keep:
                    cmd += ["--keep", args.keep]
                for kv in args.set:
                    cmd += ["--set", kv]
                result = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
                lines = [ln for ln in result.stdout.splitlines() if ln.startswith("ROW ")]
                if result.returncode != 0 or not lines:
                    raise SystemExit(f"row {sequence}/{variant}/{method} failed")
                rows.append(json.loads(lines[-1][4:]))
                print_table(rows[-1:]) if len(rows) == 1 else None
    print()
    print_table(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
