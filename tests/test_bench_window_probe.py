"""bench/window_probe.py's pair score: the protocol's AUC of one frame pair."""

import numpy as np

from bench.window_probe import PairScorer, neighbour_scores


def _moving_points(n_frames: int = 3, n: int = 400) -> np.ndarray:
    """(T, n, 3) random points translated a little per frame."""
    rng = np.random.default_rng(0)
    base = rng.uniform(-0.5, 0.5, size=(n, 3))
    step = np.array([0.05, 0.0, 0.0])
    return np.stack([base + k * step for k in range(n_frames)])


def test_an_exact_atlas_scores_full_marks():
    gt = _moving_points()
    auc, gross = PairScorer(gt.copy(), gt)(0, 2)
    assert auc == 100.0 and gross == 0.0


def test_a_swapped_frame_scores_less_and_shows_gross_errors():
    gt = _moving_points()
    points = gt.copy()
    # The atlas of frame 1 puts each (patch, u, v) on another point, far away.
    points[1] = points[1][np.random.default_rng(1).permutation(len(points[1]))]
    auc, gross = PairScorer(points, gt)(0, 1)
    assert auc < 50.0 and gross > 0.5
    scores = neighbour_scores(points, gt, 0, 3)
    assert [k for k, _, _ in scores] == [0, 1]
    assert scores[0][1] == auc  # (0, 1) is the pair scored above
