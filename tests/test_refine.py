"""The refinement stage (solver.refine) on surfaces with a known truth, and its
place in run_reconstruction's outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from solver.config import make_config
from solver.correspondence import surface_points
from solver.refine import RefineSettings, grid_edges, refine_surface

R = 10


def bump(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A curved sheet over the unit square: (..., 3) points at parameters (u, v)."""
    x, y = u - 0.5, v - 0.5
    return np.stack([x, y, 0.3 * np.exp(-(x**2 + y**2) / 0.08)], axis=-1)


def moved(points: np.ndarray, t: int) -> np.ndarray:
    """Frame t's rigid motion: a turn of 10 t degrees about z and a shift."""
    a = np.deg2rad(10.0 * t)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return points @ rot.T + np.array([0.1 * t, 0.0, 0.05 * t])


def sequence(n_frames: int = 5, slid: int = 2, slide: float = 0.06):
    """True grids (T, 1, R, R, 3), clouds, and the grids an atlas gave: the true
    ones except frame `slid`, whose material points slid along the surface."""
    axis = np.linspace(0, 1, R)
    u, v = np.meshgrid(axis, axis, indexing="ij")
    rng = np.random.default_rng(0)
    truth, start, clouds = [], [], []
    for t in range(n_frames):
        truth.append(moved(bump(u, v), t)[None])
        su, sv = (u, v) if t != slid else (u + slide * np.sin(np.pi * v), v)
        start.append(moved(bump(su, sv), t)[None])
        cu, cv = rng.uniform(0.0, 1.0, (2, 3000))
        clouds.append(moved(bump(cu, cv), t).astype(np.float32))
    return np.array(truth), np.array(start, dtype=np.float32), clouds


def test_grid_edges_are_the_u_v_and_both_diagonal_edges() -> None:
    edges = grid_edges(3, 4)
    assert edges.shape == (3 * (2 * 4 * 3 + 2 * 3 * 3), 2)
    a, b = np.divmod(edges, 16)[1].T // 4, np.divmod(edges, 16)[1].T % 4
    du, dv = np.abs(a[0] - a[1]), np.abs(b[0] - b[1])
    assert ((du <= 1) & (dv <= 1) & (du + dv >= 1)).all()
    assert (edges[:, 0] // 16 == edges[:, 1] // 16).all()  # within one patch
    assert len({tuple(sorted(e)) for e in edges.tolist()}) == len(edges)


def squared_lengths(grid: np.ndarray) -> np.ndarray:
    """(T, E) squared edge lengths of grids (T, P, R, R, 3)."""
    edges = grid_edges(grid.shape[1], grid.shape[2])
    flat = grid.reshape(len(grid), -1, 3)
    return ((flat[:, edges[:, 0]] - flat[:, edges[:, 1]]) ** 2).sum(-1)


def test_the_shared_metric_makes_every_frame_agree() -> None:
    """Chamfer cannot see a slide along the surface; the rest metric that the
    other frames agree on does: with it the slid frame's edges return to the
    others' lengths, without it they stay distorted. (A slide that keeps the
    metric, an isometry of the surface onto itself, stays: the metric cannot
    tell it apart, docs/refinement.md.)"""
    truth, start, clouds = sequence()
    rest = squared_lengths(truth)[0]
    distortion = {}
    for alpha in (0.0, 0.3):
        settings = RefineSettings(iterations=300, alpha_metric=alpha, alpha_smooth=1e-3,
                                  alpha_arap=0.0, learning_rate=2e-3)
        out = refine_surface(start, clouds, np.ones(1, bool), 1.0, settings).grid
        distortion[alpha] = np.abs(squared_lengths(out) / rest - 1).mean(axis=1)
        fit = np.linalg.norm(out[[0, 1, 3, 4]] - truth[[0, 1, 3, 4]], axis=-1).mean()
        assert fit < 0.02  # the consistent frames stay near the truth (R spacing 0.11)
    before = np.abs(squared_lengths(start)[2] / rest - 1).mean()
    assert distortion[0.0][2] > 0.5 * before
    assert distortion[0.3][2] < 0.25 * before
    assert distortion[0.3].max() < 0.3 * distortion[0.0].max()


def test_the_shared_rest_shape_brings_a_slid_frame_back() -> None:
    """A frame whose material points slid along the surface: Chamfer cannot see
    it, and the shared metric restores its edge lengths but leaves the points
    where they slid; the rigidity against the shared rest shape sees that the
    slid frame's neighbourhoods no longer have the others' shape, and moves
    its points most of the way back to the truth."""
    truth, start, clouds = sequence(slid=1, slide=0.15)
    error = {}
    for name, weights in {"metric": {"alpha_metric": 0.3, "alpha_arap": 0.0},
                          "rigidity": {"alpha_arap": 0.3, "arap_radius": 0.25}}.items():
        settings = RefineSettings(iterations=300, **weights)
        out = refine_surface(start, clouds, np.ones(1, bool), 1.0, settings).grid
        error[name] = np.linalg.norm(out - truth, axis=-1).mean(axis=(1, 2, 3))
        assert error[name][[0, 2, 3, 4]].max() < 0.03  # the others stay (spacing 0.11)
    before = np.linalg.norm(start[1] - truth[1], axis=-1).mean()
    assert error["metric"][1] > 0.7 * before
    assert error["rigidity"][1] < 0.5 * before


def test_refinement_fits_the_clouds_and_leaves_collapsed_patches_alone() -> None:
    truth, _, clouds = sequence(n_frames=3, slid=-1)
    rng = np.random.default_rng(1)
    noisy = truth + rng.normal(0, 0.01, truth.shape)
    noisy = np.concatenate([noisy, noisy + 5.0], axis=1).astype(np.float32)  # patch 1: off
    out = refine_surface(noisy, clouds, np.array([True, False]), 1.0,
                         RefineSettings(iterations=150)).grid
    assert out.shape == noisy.shape and out.dtype == np.float32
    np.testing.assert_array_equal(out[:, 1], noisy[:, 1])
    # Closer to the true surface (a dense sample of it) than the noisy start.
    from scipy.spatial import cKDTree

    cu, cv = np.random.default_rng(2).uniform(0, 1, (2, 200_000))
    for t in range(3):
        surface = cKDTree(moved(bump(cu, cv), t))
        after, _ = surface.query(out[t, 0].reshape(-1, 3))
        start, _ = surface.query(noisy[t, 0].reshape(-1, 3))
        assert after.mean() < 0.6 * start.mean()


def test_refinement_checks_its_inputs() -> None:
    truth, _, clouds = sequence(n_frames=2, slid=-1)
    ok = np.ones(1, bool)
    with pytest.raises(ValueError, match="grid must be"):
        refine_surface(truth[:, 0], clouds, ok, 1.0)
    with pytest.raises(ValueError, match="need 2 clouds"):
        refine_surface(truth, clouds[:1], ok, 1.0)
    with pytest.raises(ValueError, match="patch_ok"):
        refine_surface(truth, clouds, np.ones(2, bool), 1.0)
    with pytest.raises(ValueError, match="scale"):
        refine_surface(truth, clouds, ok, 0.0)


def test_the_fast_preset_refines_and_the_baselines_do_not() -> None:
    assert make_config("our").refine.steps > 0
    for method in ("atlasnet", "dsr", "nricp", "cc"):
        assert make_config(method).refine.steps == 0
    assert make_config("atlasnet", overrides={"refine.steps": 7}).refine.steps == 7
    for bad in ({"refine.steps": -1}, {"refine.alpha_metric": float("inf")},
                {"refine.alpha_smooth": -1.0}, {"refine.alpha_arap": -1.0},
                {"refine.arap_radius": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            make_config("our", overrides={**bad})


def test_run_reconstruction_writes_the_refined_surface(tmp_path) -> None:
    from solver.correspondence import CorrespondenceMaps
    from solver.run import run_reconstruction
    from solver.samples import make_sample

    sample = make_sample("walker", n_frames=4, n_points=500, seed=0)
    config = make_config("our", overrides={
        "schedule.iterations": 20, "model.n_patches": 3, "model.code_size": 32,
        "model.encoder_widths": (16, 32), "model.decoder_widths": (32, 32),
        "sampling.points_per_frame": 200, "sampling.atlas_points": 150,
        "outputs.eval_points": 300, "outputs.mesh_resolution": 6, "outputs.log_every": 5,
        "refine.steps": 15})
    seen = []
    report = run_reconstruction(sample.frames, config, tmp_path, progress=seen.append)
    refining = [p for p in seen if p.stage == "refining"]
    assert [p.iteration for p in refining] == [25, 30, 35]
    assert all(p.total == 35 and "refine_chamfer" in p.losses for p in refining)
    fractions = [p.fraction for p in seen]
    assert fractions == sorted(fractions)
    assert report["refinement"]["iterations"] == 15
    assert [h["iteration"] for h in report["refinement"]["history"]] == [5, 10, 15]
    assert json.loads((tmp_path / "report.json").read_text())["refinement"]["wall_s"] >= 0
    with np.load(tmp_path / "surface.npz") as s, \
            np.load(tmp_path / "surface_unrefined.npz") as u, \
            np.load(tmp_path / "reconstruction.npz") as r:
        grid, before, ok = s["grid"], u["grid"], s["patch_ok"]
        assert grid.shape == before.shape and not np.array_equal(grid, before)
        np.testing.assert_array_equal(ok, u["patch_ok"])
        # Row m of the scoring sample is the refined surface at (patch, u, v).
        for k in range(len(grid)):
            np.testing.assert_allclose(r["points"][k], surface_points(grid[k], r["patch"],
                                                                      r["uv"]), atol=1e-6)
    maps = CorrespondenceMaps.load(tmp_path / "correspondences.npz")
    with np.load(tmp_path / "input.npz") as d:
        inputs = [d[f"points_{k}"] for k in range(len(grid))]
    for k in range(len(grid)):
        patch, uv = maps.frame(k)
        assert ok[patch].all() and (uv >= 0).all() and (uv <= 1).all()
        # Each input point's (patch, u, v) lies on the refined surface near it.
        gap = np.linalg.norm(surface_points(grid[k], patch, uv) - inputs[k], axis=1)
        spread = np.linalg.norm(inputs[k].max(0) - inputs[k].min(0))
        assert np.median(gap) < 0.05 * spread


def test_no_refinement_leaves_no_unrefined_surface(tmp_path) -> None:
    from solver.run import run_reconstruction
    from solver.samples import make_sample

    sample = make_sample("walker", n_frames=3, n_points=400, seed=0)
    config = make_config("our", overrides={"schedule.iterations": 10, "model.n_patches": 2,
                                           "model.code_size": 16, "model.encoder_widths": (16,),
                                           "model.decoder_widths": (16,),
                                           "sampling.points_per_frame": 100,
                                           "sampling.atlas_points": 100,
                                           "outputs.eval_points": 200,
                                           "outputs.mesh_resolution": 5, "refine.steps": 0})
    report = run_reconstruction(sample.frames, config, tmp_path)
    assert report["refinement"] is None
    assert not (tmp_path / "surface_unrefined.npz").exists()
