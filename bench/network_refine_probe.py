"""Refine the trained atlas network (its decoder and frame codes) with the
refinement's energy instead of the free grid vertices, and score it.

The refinement stage (solver/refine.py) moves every grid vertex of every
frame on its own. From the trained atlas it stops in a higher basin than
from the slide-free truth (docs/refinement.md). Here the same energy (Chamfer
both ways plus the rigidity against one shared rest shape, the same rings)
moves the network's weights and codes instead: a change of the weights moves
whole regions of every frame at once, a change of a code a whole frame.
With `--then-refine` the stage's own 300 steps follow, from the network's
grids. Reads a folder kept by `bench/accuracy.py --keep` (its checkpoint.pt,
input.npz, report.json, surface_unrefined.npz, reconstruction.npz).

    python bench/network_refine_probe.py /tmp/rob/walking_cat-plain-s4-a0 walking_cat
    python bench/network_refine_probe.py /tmp/rec walking_cat --steps 200 --lr 1e-4 --then-refine
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import ground_truth
from bench.refine_probe import print_scores
from solver.correspondence import sample_frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("output", type=Path)
    parser.add_argument("sequence")
    parser.add_argument("--variant", default="plain", choices=["plain", "rotated", "noisy"])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--lr", type=float, default=1e-4, help="Adam's, for weights and codes")
    parser.add_argument("--rest-lr", type=float, default=4e-3, help="Adam's, for the rest shape")
    parser.add_argument("--alpha-arap", type=float, default=1e-3)
    parser.add_argument("--chunk", type=int, default=8, help="frames a backward pass holds")
    parser.add_argument("--then-refine", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()

    import torch
    from pykdtree.kdtree import KDTree

    from solver.config import SolverConfig
    from solver.optimize import Trainer
    from solver.pipelines.prepare import prepare_training
    from solver.reconstruction import Reconstruction
    from solver.refine import (
        RefineSettings,
        _rigidity,
        _samples,
        arap_rings,
        grid_edges,
        refine_surface,
    )
    from solver.sequence import validate_frames
    from solver.uv import grid_uv

    torch.set_num_threads(args.threads)
    gt, _ = ground_truth(args.sequence, args.variant)
    report = json.loads((args.output / "report.json").read_text())
    config = SolverConfig.from_dict(report["config"])
    with np.load(args.output / "input.npz") as d:
        clouds = [d[f"points_{k}"] for k in range(len(d.files))]
    with np.load(args.output / "surface_unrefined.npz") as s:
        start_grid, patch_ok = s["grid"], s["patch_ok"]
    with np.load(args.output / "reconstruction.npz") as rec:
        kept_points, uv, patch = rec["points"], rec["uv"], rec["patch"]
    run = prepare_training(validate_frames(clouds), config)
    trainer = Trainer(run.normalised, run.config, run.device)
    trainer.load(args.output / "checkpoint.pt")
    recon = Reconstruction(trainer.model, run.normalised, run.centre, run.scale, run.config,
                           run.device, run.rotations, run.translations)
    decoder = trainer.model.decoder.train()
    n_frames, r = len(clouds), start_grid.shape[2]
    kept = np.flatnonzero(patch_ok)

    # The refinement's units: user coordinates less the first cloud's mean, / scale.
    origin = np.asarray(clouds[0], np.float64).mean(axis=0)
    scale = float(report["normalisation"]["scale"])
    rot = torch.from_numpy(np.asarray(recon.rotations, np.float32))  # (T, 3, 3)
    trans = torch.from_numpy(np.asarray(recon.translations, np.float32))  # (T, 3)
    shift = torch.from_numpy(((recon.centre - origin) / scale).astype(np.float32))
    ratio = recon.scale / scale
    axis = grid_uv(r)
    u, v = np.meshgrid(axis, axis, indexing="ij")
    uv_grid = torch.from_numpy(np.broadcast_to(np.stack([u, v], -1).reshape(1, -1, 2),
                                               (decoder.n_patches, r * r, 2)).astype(np.float32))
    codes = recon.codes.detach().clone().requires_grad_(True)

    def grid_of(frames: np.ndarray) -> torch.Tensor:
        """(C, K, R, R, 3) the network's grids of frames, the refinement's units."""
        pts, _ = decoder(uv_grid, codes[frames])  # (C, P, R^2, 3) training coordinates
        f = torch.from_numpy(frames)
        flat = (pts.reshape(len(frames), -1, 3) - trans[f, None]) @ rot[f]
        out = flat * ratio + shift
        return out.reshape(len(frames), decoder.n_patches, r, r, 3)[:, kept]

    everything = np.arange(n_frames)
    with torch.no_grad():
        x0 = torch.cat([grid_of(everything[lo:lo + args.chunk])
                        for lo in range(0, n_frames, args.chunk)])
    check = (x0.numpy() * scale + origin) - start_grid[:, kept]
    print(f"network grid vs surface_unrefined.npz: max {np.abs(check).max():.2e} (user units)")
    edges = torch.from_numpy(grid_edges(kept.size, r))
    flat0 = x0.reshape(n_frames, -1, 3)
    spacing2 = float((flat0[:, edges[:, 0]] - flat0[:, edges[:, 1]]).pow(2).sum(-1).mean())
    settings = RefineSettings()
    centre, ring, ring_w = (torch.from_numpy(a) for a in arap_rings(
        x0.numpy(), settings.arap_neighbours, max(settings.arap_radius, 2 * spacing2**0.5),
        seed=report["seed"]))
    rest = x0[n_frames // 2].reshape(-1, 3).clone().requires_grad_(True)
    rotations = torch.zeros((n_frames, len(centre), 3, 3))
    clouds_n = [np.ascontiguousarray((np.asarray(c, np.float64) - origin) / scale,
                                     dtype=np.float32) for c in clouds]
    trees = [KDTree(c) for c in clouds_n]
    cloud_t = [torch.from_numpy(c) for c in clouds_n]
    weights = [p for p in decoder.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam([{"params": [*weights, codes], "lr": args.lr},
                                  {"params": [rest], "lr": args.rest_lr}])
    rng = np.random.default_rng(report["seed"])
    matches: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
    started = time.monotonic()
    for it in range(args.steps):
        decay = 0.5 * (1 + np.cos(np.pi * it / args.steps))
        optimiser.param_groups[0]["lr"] = args.lr * decay
        optimiser.param_groups[1]["lr"] = args.rest_lr * decay
        refresh = it % settings.match_every == 0
        optimiser.zero_grad(set_to_none=True)
        sums = {"chamfer": 0.0, "arap": 0.0}
        for lo in range(0, n_frames, args.chunk):
            frames = everything[lo:lo + args.chunk]
            x = grid_of(frames)
            samples = _samples(x)
            if refresh:
                detached = samples.detach().numpy()
                for j, k in enumerate(frames):
                    _, near = trees[k].query(detached[j])
                    pick = rng.choice(len(clouds_n[k]),
                                      min(len(clouds_n[k]), settings.cloud_points), replace=False)
                    _, near_s = KDTree(np.ascontiguousarray(detached[j])).query(clouds_n[k][pick])
                    matches[k] = (cloud_t[k][torch.from_numpy(near.astype(np.int64))],
                                  cloud_t[k][torch.from_numpy(pick)],
                                  torch.from_numpy(near_s.astype(np.int64)))
            chamfer = sum((samples[j] - matches[k][0]).pow(2).sum(-1).mean()
                          + (samples[j, matches[k][2]] - matches[k][1]).pow(2).sum(-1).mean()
                          for j, k in enumerate(frames)) / n_frames
            part = _rigidity(x, rest, centre, ring, ring_w, rotations[lo:lo + args.chunk],
                             refresh) / spacing2
            part = (torch.sqrt(part + settings.arap_robust**2) - settings.arap_robust) * ring_w
            arap = part.sum() / (ring_w.sum().clamp_min(1) * n_frames)
            (chamfer + args.alpha_arap * arap).backward()
            sums["chamfer"] += float(chamfer.detach())
            sums["arap"] += float(arap.detach())
        optimiser.step()
        if (it + 1) % 25 == 0 or it == 0:
            total = sums["chamfer"] + args.alpha_arap * sums["arap"]
            print(f"[{time.monotonic() - started:6.1f}s] {it + 1} total={total:.3e} "
                  f"chamfer={sums['chamfer']:.3e} arap={sums['arap']:.3e}", file=sys.stderr,
                  flush=True)
    wall = time.monotonic() - started

    with torch.no_grad():
        x = torch.cat([grid_of(everything[lo:lo + args.chunk])
                       for lo in range(0, n_frames, args.chunk)])
    network = start_grid.copy()
    network[:, kept] = (x.numpy().astype(np.float64) * scale + origin).astype(np.float32)
    rows = [("kept", kept_points), ("atlas", sample_frames(start_grid, patch, uv)),
            ("network", sample_frames(network, patch, uv))]
    if args.then_refine:
        refined = refine_surface(network, clouds, patch_ok, scale, settings, seed=report["seed"])
        rows.append(("+refined", sample_frames(refined.grid, patch, uv)))
    print_scores(rows, gt, f"steps {args.steps} lr {args.lr}")
    print(f"network refinement {wall:.1f} s")


if __name__ == "__main__":
    main()
