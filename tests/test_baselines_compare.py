"""Pieces of bench/compare.py: the pair cache, the peers' adapters, stored rows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.compare import CachedPairs, format_row, icp_match, stored_ours, subsample
from solver.evaluation import evaluate_matches, normalise_vertices
from solver.samples import make_sample


@pytest.fixture(scope="module")
def walker():
    s = make_sample("walker", n_frames=3, n_points=500, seed=2)
    gt = normalise_vertices(s.gt_vertices)
    g = s.gt_vertices.astype(np.float64)
    centre, scale = g[0].mean(axis=0), (g[0].max(axis=0) - g[0].min(axis=0)).max()
    return gt, [(f - centre) / scale for f in s.frames]


def test_subsample_is_fixed_per_frame_and_keeps_small_frames():
    clouds = [np.random.default_rng(k).normal(size=(50 + k, 3)) for k in range(3)]
    first, again = subsample(clouds, 20, 0), subsample(clouds, 20, 0)
    assert all(len(c) == 20 for c in first)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert np.array_equal(subsample(clouds, 100, 0)[0], clouds[0])


def test_cached_pairs_solves_each_pair_once_and_follows_the_nearest_point():
    pts = [np.eye(3), np.eye(3) + 1.0]
    calls = []

    def solve(a, b):
        calls.append((a, b))
        return pts[a] + 10.0 * (b - a)

    match = CachedPairs(pts, solve)
    query = np.array([[0.9, 0.1, 0.0], [0.0, 0.0, 1.1]])
    assert np.allclose(match(0, 1, query), [[11, 10, 10], [10, 10, 11]])
    match(0, 1, query)
    assert calls == [(0, 1)]


def test_rigid_icp_peer_recovers_a_rigid_motion(walker):
    pytest.importorskip("open3d", reason="open3d is in the optional bench extra")
    gt, clouds = walker
    a = np.deg2rad(10)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    moved = [clouds[0], clouds[0] @ rot.T + 0.05]
    match = icp_match(moved, seed=0)
    assert np.allclose(match(0, 1, gt[0]), gt[0] @ rot.T + 0.05, atol=0.01)
    # On the deforming walker, rigid ICP beats leaving the points where they are.
    icp = evaluate_matches(icp_match(clouds, 0), gt, n_pairs=3, seed=1)
    identity = evaluate_matches(lambda a, b, p: p, gt, n_pairs=3, seed=1)
    assert icp.sL2 <= identity.sL2


def test_stored_rows_of_accuracy_json(tmp_path):
    path = tmp_path / "rows.json"
    row = {"sequence": "walking_cat", "variant": "plain", "method": "our", "preset": "fast",
           "sL2": 40.0, "rank": 2.0, "AUC": 85.0, "CD": 0.9, "pairs": 500, "wall_s": 400.0}
    path.write_text(json.dumps([row]))
    got = stored_ours(str(path), "walking_cat", "plain")
    assert got is not None and got["sL2"] == 40.0 and "stored" in got["method"]
    assert stored_ours(str(path), "walking_cat", "rotated") is None
    assert "40.00" in format_row(got)
    assert "not installed" in format_row({**got, "error": "not installed: x"})
