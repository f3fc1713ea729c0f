"""bench/robustness.py scores a kept run twice: its result and, where the run
refined, its trained atlas before refinement (surface_unrefined.npz)."""

import json
from pathlib import Path

import numpy as np

from bench.robustness import score
from solver.correspondence import sample_frames


def bent_grids(n_frames: int = 4, r: int = 8) -> np.ndarray:
    """(T, 1, R, R, 3): one unit-square patch bent more in each frame."""
    u, v = np.meshgrid(np.linspace(0, 1, r), np.linspace(0, 1, r), indexing="ij")
    frames = []
    for t in range(n_frames):
        bend = 0.5 * t
        x = np.sin(bend * u) / bend if bend else u
        z = (1 - np.cos(bend * u)) / bend if bend else 0 * u
        frames.append(np.stack([x, v, z], -1)[None])
    return np.stack(frames)


def keep(folder: Path, grids: np.ndarray, unrefined: np.ndarray | None) -> None:
    r = grids.shape[2]
    u, v = np.meshgrid(np.linspace(0, 1, r), np.linspace(0, 1, r), indexing="ij")
    uv, patch = np.c_[u.ravel(), v.ravel()], np.zeros(r * r, dtype=np.int64)
    folder.mkdir()
    np.savez(folder / "reconstruction.npz", points=sample_frames(grids, patch, uv),
             patch=patch, uv=uv)
    if unrefined is not None:
        np.savez(folder / "surface_unrefined.npz", grid=unrefined,
                 patch_ok=np.ones(1, dtype=bool))
    (folder / "report.json").write_text(json.dumps({"wall_s": 12.5}))


def test_the_result_and_the_atlas_before_refinement_are_scored_apart(tmp_path):
    grids = bent_grids()
    gt = grids.reshape(len(grids), -1, 3)  # the ground truth: the grid's own vertices
    slid = grids.copy()
    slid[2, 0] = np.roll(grids[2, 0], 2, axis=0)  # frame 2's material slid two rows along u
    keep(tmp_path / "refined", grids, unrefined=slid)
    keep(tmp_path / "atlas_only", slid, unrefined=None)

    refined = score(tmp_path / "refined", gt)
    atlas_only = score(tmp_path / "atlas_only", gt)

    assert refined["sL2"] < 1e-3 and refined["gross"] == 0.0
    assert refined["atlas_AUC"] < refined["AUC"] - 1.0
    assert np.isclose(refined["atlas_AUC"], atlas_only["AUC"])
    assert np.isclose(refined["atlas_sL2"], atlas_only["sL2"])
    assert np.isnan(atlas_only["atlas_AUC"]) and refined["wall_s"] == 12.5
