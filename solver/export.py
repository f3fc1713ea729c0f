"""The GLB files of a finished run's output folder (numpy only).

Reads the folder's surface.npz (docs/CONTRACTS.md) and writes animation.glb (one
animated file) and frames/{k}.glb (one per frame) beside it with solver.gltf.
Only the atlas methods write a surface (solver.config.has_surface).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from solver.gltf import animation_glb, frame_glb


def write_glbs(outdir: str | Path) -> None:
    """animation.glb and frames/{k}.glb from outdir/surface.npz; OSError if absent."""
    outdir = Path(outdir)
    with np.load(outdir / "surface.npz") as s:
        grid, axis, ok = s["grid"], s["uv_axis"], s["patch_ok"]
    (outdir / "animation.glb").write_bytes(animation_glb(grid, axis, ok))
    (outdir / "frames").mkdir(exist_ok=True)
    for k in range(len(grid)):
        (outdir / "frames" / f"{k}.glb").write_bytes(frame_glb(grid[k], axis, ok))
