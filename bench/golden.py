"""Safety net for refactors: hashes of every method's outputs for a fixed seed.

Runs `tcsr reconstruct --glb` (one thread, seed 0) with a tiny configuration of
each method on a generated walker, then prints one line per output: the
SHA-256 (first 16 hex digits) of the trained weights (every tensor of
checkpoint.pt's model), of every array of every .npz, of every GLB, of the
report's loss history and quality verdict, and the `tcsr evaluate` scores.
A refactor that keeps behaviour keeps every line. The table goes to stdout;
`--save FILE` writes it and `--check FILE` compares against it (exit 1 on a
difference).

    .venv/bin/python bench/golden.py --save /tmp/golden-before.txt
    .venv/bin/python bench/golden.py --check /tmp/golden-before.txt
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

TCSR = str(Path(sys.executable).with_name("tcsr"))

# Tiny but complete: every stage of each method runs (the atlas methods'
# refinement and recovery included).
ATLAS = ["--iterations", "40", "--set", "model.n_patches=4", "--set", "model.code_size=32",
         "--set", "model.encoder_widths=16,32", "--set", "model.decoder_widths=32,32",
         "--set", "sampling.points_per_frame=100", "--set", "sampling.atlas_points=100",
         "--set", "sampling.late_atlas_points=200", "--set", "sampling.metric_points=8",
         "--set", "outputs.mesh_resolution=6", "--set", "outputs.eval_points=200",
         "--set", "input.max_points=400", "--set", "outputs.log_every=10",
         "--set", "refine.steps=10", "--set", "progressive.frame_steps=5"]
RUNS: dict[str, list[str]] = {
    "our": ["--method", "our", *ATLAS],
    "our-recovery": ["--method", "our", *ATLAS, "--set", "quality.recovery_attempts=1",
                     "--set", "quality.strain_check=0", "--set", "quality.strain_poor=0"],
    "our-paper": ["--method", "our", "--preset", "paper", *ATLAS, "--set", "losses.rigid_copies=3",
                  "--set", "sampling.late_atlas_points=0", "--set", "sampling.metric_points=0"],
    "atlasnet": ["--method", "atlasnet", *ATLAS],
    "dsr": ["--method", "dsr", *ATLAS],
    "nricp": ["--method", "nricp", "--set", "nricp.source_points=100",
              "--set", "input.max_points=400"],
    "cc": ["--method", "cc", "--iterations", "30", "--set", "model.code_size=32",
           "--set", "model.encoder_widths=16,32", "--set", "model.decoder_widths=32,32",
           "--set", "sampling.points_per_frame=100", "--set", "input.max_points=400",
           "--set", "outputs.log_every=10"],
}


def digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def array_digest(a: np.ndarray) -> str:
    return digest(str(a.dtype).encode() + str(a.shape).encode() + np.ascontiguousarray(a).tobytes())


def weights_digest(path: Path) -> str:
    import torch

    payload = torch.load(path, map_location="cpu", weights_only=False)
    state = payload["model"]
    h = hashlib.sha256()
    for name in sorted(state):
        h.update(name.encode())
        h.update(state[name].detach().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def outputs(name: str, outdir: Path, gt: Path) -> list[str]:
    lines = []
    if (outdir / "checkpoint.pt").is_file():
        lines.append(f"{name} weights {weights_digest(outdir / 'checkpoint.pt')}")
    for npz in sorted(outdir.glob("*.npz")):
        with np.load(npz) as z:
            for key in sorted(z.files):
                lines.append(f"{name} {npz.name}:{key} {array_digest(z[key])}")
    for glb in sorted(outdir.rglob("*.glb")):
        lines.append(f"{name} {glb.relative_to(outdir)} {digest(glb.read_bytes())}")
    report = json.loads((outdir / "report.json").read_text())
    history = [{k: v for k, v in row.items() if not k.endswith("_s")}
               for row in report.get("history", [])]
    lines.append(f"{name} report.history {digest(json.dumps(history).encode())}")
    quality = report.get("quality") or {}
    lines.append(f"{name} report.quality {quality.get('verdict')} "
                 f"attempts={len(quality.get('attempts') or [])}")
    scores = subprocess.run([TCSR, "evaluate", str(outdir), str(gt), "--pairs", "50"],
                            capture_output=True, text=True, check=True).stdout.strip()
    lines.append(f"{name} scores {scores}")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--save", type=Path)
    parser.add_argument("--check", type=Path)
    parser.add_argument("--only", nargs="+", choices=RUNS)
    args = parser.parse_args()
    lines: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        subprocess.run([TCSR, "sample", "walker", "-o", str(root / "sample"), "--frames", "6",
                        "--points", "400"], check=True, capture_output=True)
        seq, gt = root / "sample" / "points.npz", root / "sample" / "walker.npz"
        for name, flags in RUNS.items():
            if args.only and name not in args.only:
                continue
            out = root / name
            glb = ["--glb"] if name not in ("nricp", "cc") else []  # no surface: no GLB
            subprocess.run([TCSR, "reconstruct", str(seq), "-o", str(out), *glb, "--quiet",
                            "--threads", "1", "--seed", "0", *flags],
                           check=True, capture_output=True)
            for line in outputs(name, out, gt):
                print(line, flush=True)
                lines.append(line)
    if args.save:
        args.save.write_text("\n".join(lines) + "\n")
    if args.check:
        want = args.check.read_text().splitlines()
        if args.only:
            want = [w for w in want if w.split()[0] in args.only]
        missing, extra = sorted(set(want) - set(lines)), sorted(set(lines) - set(want))
        for w in missing:
            print(f"- {w}")
        for w in extra:
            print(f"+ {w}")
        print("same" if not missing and not extra else "DIFFERENT")
        return 1 if missing or extra else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
