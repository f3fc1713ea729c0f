"""Progressive sampling, regular UV points, the evaluation protocol and
frame-to-frame queries (numpy parts of the solver)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from solver.config import SolverConfig, make_config
from solver.correspondence import CorrespondenceMaps, map_frame, surface_points
from solver.evaluation import (
    draw_pairs,
    evaluate_atlas,
    evaluate_matches,
    normalise_vertices,
    pair_errors,
)
from solver.schedule import FrameSampler, window_at
from solver.uv import regular_uv_points, scoring_uv


def test_window_starts_in_the_middle_and_widens_alternating() -> None:
    assert window_at(0.0, 35) == (15, 20)
    assert window_at(0.15, 35) == (15, 20)
    assert window_at(0.75, 35) == (0, 35)
    assert window_at(1.0, 35) == (0, 35)
    sizes, previous = [], (15, 20)
    for progress in np.linspace(0.15, 0.75, 400):
        lo, hi = window_at(progress, 35)
        assert lo <= previous[0] and hi >= previous[1]  # never shrinks
        assert (previous[0] - lo) + (hi - previous[1]) <= 1  # one frame at a time
        sizes.append(hi - lo)
        previous = (lo, hi)
    assert window_at(0.45, 35)[1] - window_at(0.45, 35)[0] == pytest.approx(20, abs=1)
    # Alternating sides: after two added frames one was added on each side.
    assert window_at(0.15 + 2.01 / 30 * 0.6, 35) == (14, 21)
    assert window_at(0.0, 3) == (0, 3)


def test_window_end_from_steps_per_frame() -> None:
    """progressive_frame_steps k: the window ends k steps per added frame after
    its start, capped at progressive_end; resolving twice changes nothing."""

    from solver.config import effective_window_end, make_config

    config = make_config("our", "fast", {"schedule.iterations": 9000, "progressive.start": 0.05,
                                         "progressive.end": 0.75, "progressive.frame_steps": 105})
    assert effective_window_end(config, 35) == 0.4  # 0.05 + 30 x 105 / 9000, exactly
    resolved = config.replace({"progressive.end": effective_window_end(config, 35)})
    assert effective_window_end(resolved, 35) == 0.4
    assert effective_window_end(config, 100) == 0.75  # 0.05 + 95 x 105 / 9000 > the cap
    assert effective_window_end(config, 5) == 0.05  # nothing to add
    with_floor = config.replace({"schedule.iterations_per_frame": 170})  # 175 frames: 29,750 steps
    assert effective_window_end(with_floor, 175) == 0.65
    assert effective_window_end(config.replace({"progressive.frame_steps": 0}), 35) == 0.75
    with pytest.raises(ValueError, match=r"progressive\.frame_steps"):
        make_config("our", overrides={"progressive.frame_steps": -1})


def test_baselines_leave_our_terms_out() -> None:
    """AtlasNet and DSR as published: Chamfer (and DSR's terms) on PyTorch's
    default start, none of the fast preset's terms or window."""
    from solver.config import make_config

    ours = make_config("our")
    assert ours.losses.alpha_jump > 0 and ours.losses.alpha_mc > 0 and ours.model.uv_gain > 1
    for method in ("atlasnet", "dsr", "nricp", "cc"):
        config = make_config(method)
        losses = config.losses
        assert losses.alpha_jump == 0 and losses.alpha_mc == 0 and not config.progressive.enabled
    assert make_config("atlasnet").model.uv_gain == 1 and make_config("dsr").model.uv_gain == 1


def test_sampler_pairs_are_adjacent_and_inside_the_window() -> None:
    rng = np.random.default_rng(0)
    sampler = FrameSampler(35, delta=2)
    pairs = sampler.pairs(0.0, 500, rng)
    assert pairs.min() >= 15 and pairs.max() < 20
    assert np.all(pairs[:, 0] != pairs[:, 1])
    assert np.abs(pairs[:, 0] - pairs[:, 1]).max() <= 2
    counts = sampler.counts[15:20]
    assert counts.min() > 0.6 * counts.max()  # balanced by inverse counts
    random_pairs = FrameSampler(35, mode="random", progressive=False).pairs(0.5, 500, rng)
    assert np.abs(random_pairs[:, 0] - random_pairs[:, 1]).max() > 10


def test_frames_seen_less_are_drawn_more() -> None:
    sampler = FrameSampler(10, progressive=False)
    sampler.counts[:] = 1000
    sampler.counts[3] = 0
    pairs = sampler.pairs(0.5, 20, np.random.default_rng(1))
    assert (pairs == 3).sum() >= 15


def test_regular_uv_points_are_more_regular_than_random() -> None:
    rng = np.random.default_rng(0)
    random = rng.uniform(size=(300, 2))
    regular = regular_uv_points(300, np.random.default_rng(0))
    assert regular.min() >= 0 and regular.max() <= 1

    def min_spacing(p):
        return cKDTree(p).query(p, k=2)[0][:, 1].min()

    assert min_spacing(regular) > 5 * min_spacing(random)


def test_scoring_uv_spreads_the_budget_over_kept_patches() -> None:
    ok = np.array([True, False, True, True])
    uv, patch = scoring_uv(4, ok, 3125)
    assert uv.shape == (3125, 2) and patch.shape == (3125,)
    assert set(np.unique(patch)) == {0, 2, 3}
    counts = np.bincount(patch, minlength=4)
    assert counts[1] == 0 and counts.max() - counts[counts > 0].min() <= 1
    np.testing.assert_array_equal(uv[patch == 2][:1041], uv[patch == 3][:1041])
    with pytest.raises(ValueError, match="collapsed"):
        scoring_uv(2, np.zeros(2, bool), 10)


def _toy_sequence(t=6, v=400, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.5, 0.5, size=(v, 3))
    return np.stack([base + 0.02 * k * np.array([1.0, 0, 0]) for k in range(t)]).astype(np.float32)


def test_perfect_atlas_scores_perfectly() -> None:
    gt = _toy_sequence()
    scores = evaluate_atlas(gt, gt, n_pairs=50)
    assert scores.sL2 == pytest.approx(0.0)
    assert scores.rank == pytest.approx(0.0)
    assert scores.AUC == pytest.approx(100.0)
    assert scores.CD == pytest.approx(0.0, abs=1e-9)
    # tracked points without a surface: the same scores, no CD
    tracked = evaluate_atlas(gt, gt, n_pairs=50, surface=False)
    assert tracked.CD is None and tracked.AUC == scores.AUC


def test_scrambled_atlas_scores_badly() -> None:
    gt = _toy_sequence()
    rng = np.random.default_rng(3)
    scrambled = np.stack([f[rng.permutation(len(f))] for f in gt])
    scores = evaluate_atlas(scrambled, gt, n_pairs=50)
    assert scores.sL2 > 300 and scores.AUC < 30 and scores.rank > 20
    assert scores.CD == pytest.approx(0.0, abs=1e-9)  # same point sets: Chamfer is blind to it


def test_pair_errors_rank_counts_strictly_closer_vertices() -> None:
    gt_b = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    predicted = np.array([2, 1, 2, 3])  # vertex 0 predicted at vertex 2, the rest right
    error, rank = pair_errors(gt_b, predicted)
    np.testing.assert_allclose(error, [2, 0, 0, 0])
    # Vertices 0 (k_gt itself) and 1 are closer to vertex 0 than vertex 2 is.
    np.testing.assert_allclose(rank, [0.5, 0, 0, 0])


def test_evaluate_matches_and_pairs() -> None:
    gt = _toy_sequence()
    pairs = draw_pairs(6, 100, seed=0)
    assert np.all(pairs[:, 0] != pairs[:, 1])
    scores = evaluate_matches(lambda a, b, pts: gt[b], gt, n_pairs=20)
    assert scores.AUC == pytest.approx(100.0) and scores.CD is None


def test_normalisation_follows_the_first_frame() -> None:
    gt = _toy_sequence() * 5 + 3
    norm = normalise_vertices(gt)
    np.testing.assert_allclose(norm[0].mean(0), 0, atol=1e-6)
    assert (norm[0].max(0) - norm[0].min(0)).max() == pytest.approx(1.0)


def test_surface_points_interpolate_bilinear_maps_exactly() -> None:
    r = 5
    axis = np.linspace(0, 1, r)
    u, v = np.meshgrid(axis, axis, indexing="ij")
    def f(u, v):
        return np.stack([u, v, 2 * u * v + u], axis=-1)

    grid = np.stack([f(u, v), f(u, v) + 1.0])  # (P=2, R, R, 3)
    rng = np.random.default_rng(0)
    uv = rng.uniform(size=(50, 2))
    patch = rng.integers(0, 2, size=50)
    expected = f(uv[:, 0], uv[:, 1]) + patch[:, None]
    np.testing.assert_allclose(surface_points(grid, patch, uv), expected, atol=1e-5)
    with pytest.raises(ValueError):
        surface_points(grid[0], patch, uv)


def test_map_frame_follows_the_shared_uv(tmp_path) -> None:
    r = 4
    axis = np.linspace(0, 1, r)
    u, v = np.meshgrid(axis, axis, indexing="ij")
    plane = np.stack([u, v, np.zeros_like(u)], axis=-1)[None]
    grid = np.stack([plane, plane + np.array([0, 0, 1.0])])  # (T=2, P=1, R, R, 3)
    inputs = [np.array([[0.2, 0.3, 0.0], [0.9, 0.9, 0.0]]), np.array([[0.2, 0.3, 1.0]])]
    maps = CorrespondenceMaps.from_frames([
        (np.zeros(2, np.int16), inputs[0][:, :2].astype(np.float32)),
        (np.zeros(1, np.int16), inputs[1][:, :2].astype(np.float32)),
    ])
    maps.save(tmp_path / "c.npz")
    maps = CorrespondenceMaps.load(tmp_path / "c.npz")
    points, nearest = map_frame(maps, grid, inputs, 0, 1)
    np.testing.assert_allclose(points, inputs[0] + [0, 0, 1], atol=1e-6)
    np.testing.assert_array_equal(nearest, [0, 0])
    with pytest.raises(IndexError):
        map_frame(maps, grid, inputs, 0, 2)


@pytest.mark.shared_data
def test_protocol_on_the_real_walking_cat(shared_data) -> None:
    """The protocol's two reference points of docs/evaluation.md on the real data:
    a perfect atlas scores near the ceiling, independent samples near zero."""
    import trimesh

    with np.load(shared_data / "walking_cat.npz") as d:
        vertices, faces = d["vertices"], d["faces"]
    gt = normalise_vertices(vertices)
    mesh = trimesh.Trimesh(gt[0], faces, process=False)
    points, face_index = trimesh.sample.sample_surface(mesh, 3125, seed=0)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[face_index], points)
    perfect = np.einsum("tfkc,fk->tfc", gt[:, faces[face_index]], bary)
    scores = evaluate_atlas(perfect, gt, n_pairs=100)
    assert scores.AUC > 99.0 and scores.sL2 < 6.0 and scores.rank < 0.2
    independent = np.stack([
        trimesh.sample.sample_surface(trimesh.Trimesh(g, faces, process=False), 3125, seed=t)[0]
        for t, g in enumerate(gt)
    ])
    scores = evaluate_atlas(independent, gt, n_pairs=100)
    assert scores.AUC < 10.0 and scores.sL2 > 300


def test_parameters_are_named_by_their_path_and_a_flat_name_gets_a_hint() -> None:
    """Overrides take a path or nested sections; an unknown name is refused with
    the path it most likely meant (the flat names of earlier versions)."""
    by_path = make_config("our", overrides={"model.code_size": 32, "schedule.iterations": 9})
    nested = make_config("our", overrides={"model": {"code_size": 32},
                                           "schedule": {"iterations": 9}})
    assert by_path == nested and by_path.model.code_size == 32
    with pytest.raises(ValueError, match=r"'iterations'; did you mean 'schedule\.iterations'"):
        make_config("our", overrides={"iterations": 9})
    with pytest.raises(ValueError, match=r"'refine_iterations'; did you mean 'refine\.steps'"):
        make_config("our", overrides={"refine_iterations": 9})
    with pytest.raises(ValueError, match=r"unknown parameter 'model'$"):
        make_config("our", overrides={"model": 3})


def test_a_flat_configuration_stored_by_an_earlier_version_is_read() -> None:

    stored = {"method": "our", "preset": "fast", "iterations": 30, "n_patches": 4,
              "refine_iterations": 0, "code_gain": 1.0, "progressive": False}
    config = SolverConfig.from_dict(stored)
    assert (config.schedule.iterations, config.model.n_patches, config.refine.steps) == (30, 4, 0)
    assert not config.progressive.enabled
    assert SolverConfig.from_dict(config.to_dict()) == config


def test_a_configuration_stored_before_the_rigidity_term_refines_as_it_did() -> None:
    """A job or checkpoint stored when the refinement had a shared metric and no
    rigidity term runs that refinement, not both terms at once."""
    flat = {"method": "our", "preset": "fast", "refine_alpha_metric": 1e-3,
            "refine_alpha_smooth": 1e-3, "n_patches": 4}
    sectioned = make_config("our", "fast", {"refine.alpha_metric": 1e-3}).to_dict()
    del sectioned["refine"]["alpha_arap"], sectioned["refine"]["arap_radius"]
    for stored in (flat, sectioned):
        config = SolverConfig.from_dict(stored)
        assert (config.refine.alpha_metric, config.refine.alpha_arap) == (1e-3, 0.0)
    today = make_config("our", "fast")
    assert today.refine.alpha_arap > 0 and SolverConfig.from_dict(today.to_dict()) == today
