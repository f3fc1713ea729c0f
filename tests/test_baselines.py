"""The nrICP and CC baselines (solver.baselines) on the project's tiny samples."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from solver.baselines.cc import (
    CCTrainer,
    DeformationNet,
    cc_losses,
    chain,
    effective_window,
    fourier_features,
    prealignment,
    random_triplets,
)
from solver.baselines.nricp import KnnGraph, NricpMatcher, NricpParams, register, rigid_icp
from solver.config import make_config
from solver.evaluation import evaluate_matches, normalise_vertices
from solver.quality import QualityReport, judge_motion, motion_fit
from solver.run import Cancelled, run_reconstruction
from solver.samples import make_sample


@pytest.fixture(scope="module")
def walker():
    """4 frames of the walker, ground truth normalised, clouds in the same units."""
    s = make_sample("walker", n_frames=4, n_points=600, seed=1)
    gt = s.gt_vertices.astype(np.float64)
    centre = gt[0].mean(axis=0)
    scale = (gt[0].max(axis=0) - gt[0].min(axis=0)).max()
    clouds = [((f - centre) / scale) for f in s.frames]
    return normalise_vertices(s.gt_vertices), clouds


def _rotation(degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_knn_graph_joins_each_point_to_its_neighbours():
    pts = np.random.default_rng(0).normal(size=(200, 3))
    graph = KnnGraph(pts, k=6)
    assert graph.edges.shape[1] == 2 and (graph.edges[:, 0] < graph.edges[:, 1]).all()
    assert len(np.unique(graph.edges, axis=0)) == len(graph.edges)
    _, nbr = cKDTree(pts).query(pts, k=7)
    edges = {tuple(e) for e in graph.edges.tolist()}
    assert all((min(i, j), max(i, j)) in edges for i in range(200) for j in nbr[i, 1:])
    with pytest.raises(ValueError, match="more than k"):
        KnnGraph(pts[:5], k=6)


def test_rigid_icp_recovers_a_small_rigid_motion(walker):
    _, clouds = walker
    src = clouds[0]
    moved = src @ _rotation(12).T + np.array([0.05, -0.02, 0.03])
    matrix = rigid_icp(src, moved)
    assert np.allclose(matrix[:3, :3], _rotation(12), atol=0.03)
    assert abs(np.linalg.det(matrix[:3, :3]) - 1) < 1e-6  # no scale, no reflection


def test_register_lands_on_the_target_and_beats_rigid(walker):
    _, clouds = walker
    params = NricpParams(source_points=300)
    src, tgt = clouds[0][:300], clouds[3]
    out = register(src, tgt, params)
    assert out.shape == src.shape
    to_target = cKDTree(tgt).query(out)[0].mean()
    start = cKDTree(tgt).query(src)[0].mean()
    assert to_target < 0.5 * start


@pytest.mark.parametrize("strategy", ["direct", "propagate-nn", "propagate-hungarian",
                                      "propagate-deform"])
def test_nricp_strategies_beat_no_correspondence(walker, strategy):
    gt, clouds = walker
    matcher = NricpMatcher(clouds, NricpParams(strategy=strategy, source_points=300))
    scores = evaluate_matches(matcher.match, gt, n_pairs=3, seed=2)
    # Identity (each vertex stays where it is) is the trivial prediction to beat.
    identity = evaluate_matches(lambda a, b, p: p, gt, n_pairs=3, seed=2)
    assert scores.CD is None
    assert scores.sL2 < identity.sL2, (strategy, scores, identity)
    if strategy == "propagate-hungarian":
        index = matcher.step_map(0, 1)
        assert len(np.unique(index)) == len(index)  # a bijection
    assert np.array_equal(matcher.match(2, 2, clouds[2][:5]), clouds[2][:5])


def test_nricp_params_reject_bad_values():
    with pytest.raises(ValueError, match="strategy"):
        NricpParams(strategy="hungarian")
    with pytest.raises(ValueError, match=r"nricp\.strategy"):
        make_config("nricp", overrides={"nricp.strategy": "nope"})


def test_random_triplets_are_distinct():
    t = random_triplets(5, 50, np.random.default_rng(0))
    assert t.shape == (50, 3) and all(len(set(r)) == 3 for r in t.tolist())
    two = random_triplets(2, 10, np.random.default_rng(0))
    assert (two[:, 0] != two[:, 1]).all() and (two[:, 0] == two[:, 2]).all()
    near = random_triplets(30, 400, np.random.default_rng(0), window=2)
    assert all(len(set(r)) == 3 for r in near.tolist())
    assert (near.max(axis=1) - near.min(axis=1) <= 2).all()
    assert near.min() == 0 and near.max() == 29  # every frame is reached
    ones = random_triplets(30, 50, np.random.default_rng(0), window=1)
    assert (np.abs(ones[:, 0] - ones[:, 1]) == 1).all() and (ones[:, 0] == ones[:, 2]).all()


def test_chain_steps_through_the_frames_between():
    assert chain(0, 7, 0) == [0, 7]
    assert chain(0, 7, 2) == [0, 2, 4, 6, 7]
    assert chain(7, 0, 3) == [7, 4, 1, 0]
    assert chain(3, 4, 2) == [3, 4]


def test_the_window_widens_on_long_sequences_to_bound_the_hops():
    assert effective_window(3, 20, 35) == 3  # walking_cat: 34 / 20 rounds up to 2
    assert effective_window(3, 20, 175) == 9  # ama_crane: 174 / 20 rounds up to 9
    assert effective_window(3, 0, 175) == 3 and effective_window(0, 20, 175) == 0
    hops = len(chain(0, 174, effective_window(3, 20, 175))) - 1
    assert hops <= 20


def test_deformation_net_starts_as_identity_and_losses_vanish_on_identical_frames():
    torch.manual_seed(0)
    net = DeformationNet(16, (16, 32), (32, 32))
    x = torch.rand(2, 3, 50, 3)
    codes = torch.zeros(2, 16)
    assert torch.equal(net(x[:, 0], codes, codes), x[:, 0])
    same = x[:, :1].expand(-1, 3, -1, -1).contiguous()
    frames = torch.tensor([[0, 1, 2], [1, 2, 0]])
    losses = cc_losses(net, same, frames, 1.0)
    assert float(losses["total"].detach()) == pytest.approx(0.0, abs=1e-6)  # float32 Chamfer
    assert float(cc_losses(net, x, frames, 1.0)["chamfer"].detach()) > 1e-3


def test_fourier_features_keep_the_point_and_add_sin_and_cos():
    points = torch.tensor([[0.0, 0.0, 0.0], [0.25, 0.5, -0.5]])
    frequencies = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    out = fourier_features(points, frequencies)
    assert out.shape == (2, 7) and torch.equal(out[:, :3], points)
    assert torch.allclose(out[1, 3:], torch.tensor([1.0, 0.0, 0.0, -1.0]), atol=1e-6)
    assert torch.allclose(out[0, 3:], torch.tensor([0.0, 0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="frequencies"):
        fourier_features(points, frequencies.T)


def _fit_opposite_halves(n_fourier: int) -> float:
    """RMS error of the method's deformation network after 200 Adam steps fitting
    a motion whose halves go opposite ways (+-0.05 along x either side of y = 0),
    with codes the size of the method's (2 x 256)."""
    torch.manual_seed(0)
    net = DeformationNet(256, (32, 64), (256, 256, 128), n_fourier=n_fourier, fourier_scale=1.5)
    points = torch.rand(1, 500, 3) - 0.5
    codes = torch.randn(2, 256) * 0.1
    wanted = torch.zeros_like(points)
    wanted[..., 0] = torch.where(points[..., 1] > 0, 0.05, -0.05)
    optimiser = torch.optim.Adam(net.decoder.parameters(), lr=1e-3)
    for _ in range(200):
        error = (net(points, codes[:1], codes[1:]) - points - wanted).pow(2).sum(-1).mean()
        optimiser.zero_grad()
        error.backward()
        optimiser.step()
    return float(error.detach()) ** 0.5


def test_fourier_features_let_the_field_differ_between_parts():
    """Given only its 3 coordinates beside 512 code entries, the point barely
    moves the first layer, and the field cannot tell a leg from the body: the
    reason CC stayed at the identity on walking_cat."""
    with_features, coordinates_only = _fit_opposite_halves(64), _fit_opposite_halves(0)
    assert with_features < 0.002, with_features  # 2e-5 here
    assert coordinates_only > 0.004, coordinates_only  # 7e-3


def _chamfer(p: np.ndarray, q: np.ndarray) -> float:
    return float((cKDTree(q).query(p)[0] ** 2).mean() + (cKDTree(p).query(q)[0] ** 2).mean())


def _tiny_cc(**overrides):
    return make_config("cc", overrides={"sampling.points_per_frame": 300, "model.code_size": 32,
                                        "model.encoder_widths": (32, 64),
                                        "model.decoder_widths": (64, 64), **overrides})


def test_prealignment_undoes_a_rigid_motion_and_the_untrained_net_puts_it_back(walker):
    """An untrained CC is the identity in the pre-aligned frames, so its match
    from a to b is exactly the alignment of a undone in b's pose."""
    _, clouds = walker
    turned = [clouds[0] @ _rotation(20.0 * k).T + np.array([0.2 * k, 0.0, 0.0])
              for k in range(4)]
    for how in ("rigid", "auto"):
        trainer = CCTrainer(turned, _tiny_cc(**{"cc.prealign": how}), torch.device("cpu"))
        assert trainer.prealignment.aligned
        assert np.abs(trainer.match(0, 3, turned[0]) - turned[3]).max() < 1e-3
    assert trainer.prealignment.ratio < 0.01  # one shape: aligned, the frames coincide
    assert trainer.prealignment.note().startswith("frames rigidly pre-aligned")
    still = CCTrainer(turned, _tiny_cc(**{"cc.prealign": "none"}), torch.device("cpu"))
    assert not still.prealignment.aligned and still.prealignment.note() is None
    with pytest.raises(ValueError, match="prealign"):
        prealignment(clouds, "sideways")


def test_auto_prealignment_leaves_frames_that_do_not_move_rigidly(walker):
    """Draws of one unmoved shape: aligning brings them no closer (ratio near
    1), so "auto" leaves them, and says why."""
    _, clouds = walker
    rng = np.random.default_rng(0)
    dense = np.concatenate([clouds[0], clouds[0] + rng.normal(0, 0.005, clouds[0].shape)])
    draws = [dense[rng.choice(len(dense), 500, replace=False)] for _ in range(4)]
    found = prealignment(draws, "auto")
    assert not found.aligned and 0.7 < found.ratio < 1.3, found.ratio
    assert np.allclose(found.rotations, np.eye(3)) and np.allclose(found.translations, 0.0)
    assert found.note().startswith("frames not pre-aligned")


def test_cc_training_learns_the_known_deformations(walker):
    """The walker's frames are known deformations of each other: CC's matches
    must follow them far better than points that stay where they are."""
    gt, clouds = walker
    config = make_config("cc", overrides={"schedule.iterations": 300,
                                          "sampling.points_per_frame": 300, "model.code_size": 32,
                                          "model.encoder_widths": (32, 64),
                                          "model.decoder_widths": (64, 64),
                                          "outputs.log_every": 10})
    trainer = CCTrainer(clouds, config, torch.device("cpu"))
    trainer.run()
    assert trainer.iteration == 300 and len(trainer.history) == 30
    moved = trainer.match(0, 3, clouds[0])
    assert moved.shape == clouds[0].shape and np.isfinite(moved).all()
    assert _chamfer(moved, clouds[3]) < 0.85 * _chamfer(clouds[0], clouds[3])
    learned = evaluate_matches(trainer.match, gt, n_pairs=12, seed=0)
    still = evaluate_matches(lambda a, b, points: points, gt, n_pairs=12, seed=0)
    assert learned.sL2 < 0.6 * still.sL2, (learned.sL2, still.sL2)  # 28.6 vs 88.6 here
    # chained through the frames between (cc_window) it still follows them
    chained = CCTrainer(clouds, make_config("cc", overrides={"cc.window": 1,
                                                             "schedule.iterations": 300,
                                                             "sampling.points_per_frame": 300,
                                                             "model.code_size": 32,
                                                             "model.encoder_widths": (32, 64),
                                                             "model.decoder_widths": (64, 64)}),
                        torch.device("cpu"))
    chained.run()
    assert evaluate_matches(chained.match, gt, n_pairs=12, seed=0).sL2 < 0.6 * still.sL2


def test_motion_fit_tells_tracks_that_follow_from_points_that_stay(walker):
    gt, _ = walker
    frames = [g.astype(np.float64) for g in gt]
    followed = motion_fit(gt, 2, frames)
    assert followed["learned"] and followed["fit"] == pytest.approx(0.0, abs=1e-9)
    still = motion_fit(np.repeat(gt[2:3], len(gt), axis=0), 2, frames)
    assert not still["learned"] and still["ratio"] == pytest.approx(1.0)
    report = QualityReport("good", ["fine"], 0.0, [], [], [], {})
    judge_motion(report, still)
    assert report.verdict == "poor" and report.reasons[0].startswith("the tracked points fit")
    assert "learned no motion" in report.reasons[0] and "fine" not in report.reasons
    with pytest.raises(ValueError, match="tracks must be"):
        motion_fit(gt[:2], 0, frames)


@pytest.mark.parametrize("method", ["nricp", "cc"])
def test_run_reconstruction_dispatches_baselines(tmp_path, walker, method):
    _, clouds = walker
    frames = [(c * 2.0 + 5.0).astype(np.float32) for c in clouds]  # user units
    extra = ({"nricp.source_points": 200, "nricp.strategy": "propagate-deform"}
             if method == "nricp" else
             {"schedule.iterations": 20, "schedule.iterations_per_frame": 10,
              "sampling.points_per_frame": 100, "model.code_size": 16,
              "model.encoder_widths": (16, 32), "model.decoder_widths": (32,),
              "outputs.log_every": 5})
    config = make_config(method, overrides={"outputs.eval_points": 150, **extra})
    seen = []
    report = run_reconstruction(frames, config, tmp_path, progress=seen.append)
    assert report["method"] == method and report["surface"] is False
    fractions = [p.fraction for p in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    with np.load(tmp_path / "reconstruction.npz") as rec:
        points, ref, idx = rec["points"], int(rec["reference"]), rec["source_index"]
    assert points.shape == (4, 150, 3) and ref == 2
    assert np.allclose(points[ref], frames[ref][idx], atol=1e-5)  # identity on its own frame
    # Tracked points stay near each frame's cloud (user units: the shape is ~2 across).
    for k in range(4):
        assert cKDTree(frames[k]).query(points[k])[0].mean() < 0.2
    with np.load(tmp_path / "correspondences.npz") as c:
        assert c["offsets"][-1] == sum(len(f) for f in frames)
        assert c["track"].max() < 150 and len(c["distance"]) == len(c["track"])
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["reference_frame"] == 2 and saved["config"]["method"] == method
    motion = saved["quality"]["motion"]
    assert set(motion) == {"fit", "still_fit", "ratio", "learned"}
    if method == "cc":  # 10 steps a frame; whether it pre-aligned, as the run's notes say
        assert saved["iterations"] == 40 and "40 iterations instead of 20" in saved["notes"][0]
        assert any(" pre-aligned" in n and "middle frame" in n for n in saved["notes"])
    if method == "nricp":  # it follows the walker's motion; 40 steps of cc need not
        assert motion["learned"], motion  # ratio 0.65 here; identity-like runs give ~1


def test_run_baseline_cancels_and_checks_the_reference(tmp_path, walker):
    _, clouds = walker
    config = make_config("nricp", overrides={"nricp.source_points": 100, "outputs.eval_points": 50})
    with pytest.raises(Cancelled):
        run_reconstruction(clouds, config, tmp_path, should_stop=lambda: True)
    with pytest.raises(ValueError, match=r"tracking\.reference_frame"):
        run_reconstruction(clouds, make_config("nricp", overrides={"tracking.reference_frame": 9}),
                           tmp_path)
