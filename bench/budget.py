"""The submit-time estimate (solver.budget) against measured runs.

    .venv/bin/python bench/budget.py [--iterations 60]

Runs `tcsr reconstruct` on sample sequences of several sizes and parameter
choices (each cut to --iterations steps, one attempt, a short refinement) and
prints, per run, the estimated and the measured peak RSS (the child's
ru_maxrss) and step time (the report's optimisation_s / iterations). The
estimate is meant to be an upper bound of the memory, at most 1.3 times it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from responsive import machine  # noqa: E402

from solver.budget import estimate  # noqa: E402
from solver.config import make_config  # noqa: E402
from solver.samples import make_sample  # noqa: E402

TCSR = str(Path(sys.executable).with_name("tcsr"))
CASES = [  # (frames, points, parameters beyond the fast preset): the runs solver.budget fits
    (10, 2000, {}),
    (40, 10000, {}),
    (120, 10000, {}),
    (40, 10000, {"sampling.late_atlas_points": 3000}),
    (40, 10000, {"model.decoder_widths": [512, 512, 512], "model.code_size": 512}),
    (40, 10000, {"losses.alpha_rigid": 1.0, "losses.rigid_copies": 4}),
    (40, 10000, {"outputs.mesh_resolution": 64, "outputs.eval_points": 20000}),
    (20, 50000, {"input.max_points": 50000}),
    (120, 2000, {}),
    (120, 2000, {"outputs.eval_points": 20000}),
    (120, 2000, {"outputs.mesh_resolution": 64}),
    (40, 2000, {"model.decoder_widths": [512, 512, 512], "model.code_size": 512}),
    (40, 2000, {"refine.steps": 0}),
]


def run(seq: Path, out: Path, params: dict) -> tuple[int, dict]:
    """`tcsr reconstruct` with params; (peak RSS bytes, report)."""
    flags = []
    for key, value in params.items():
        values = value if isinstance(value, list) else [value]
        flags += [f"--{key.replace('_', '-')}", *map(str, values)]
    proc = subprocess.Popen([TCSR, "reconstruct", str(seq), "-o", str(out), "--quiet", *flags],
                            stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    if status != 0:
        raise RuntimeError(f"tcsr reconstruct {params} failed ({status})")
    return usage.ru_maxrss * 1024, json.loads((out / "report.json").read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=60)
    args = ap.parse_args()
    short = {"schedule.iterations": args.iterations, "schedule.iterations_per_frame": 1,
             "quality.recovery_attempts": 0, "refine.steps": 20}
    print(f"machine: {machine()}; {args.iterations} steps a run")
    print("| frames x points | parameters | peak RSS estimated / measured (MiB) | ratio | "
          "step estimated / measured (ms) | largest part |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for k, (frames, points, extra) in enumerate(CASES):
            seq = Path(tmp) / f"seq{k}.npz"
            sample = make_sample("cylinder", n_frames=frames, n_points=points)
            np.savez(seq, points=np.stack(sample.frames).astype(np.float32))
            params = {**short, **extra}
            budget = estimate(make_config(overrides={**params}), frames, points)
            rss, report = run(seq, Path(tmp) / f"out{k}", params)
            step = float(report["optimisation_s"]) / max(int(report["iterations"]), 1)
            named = ", ".join(f"{key}={value}" for key, value in extra.items()) or "fast"
            print(f"| {frames} x {points} | {named} | {budget.peak_bytes / 2**20:.0f} / "
                  f"{rss / 2**20:.0f} | {budget.peak_bytes / rss:.2f} | "
                  f"{1000 * budget.step_s:.0f} / {1000 * step:.0f} | "
                  f"{budget.largest_part()} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
