"""The evaluation protocol of EVALUATION.md (numpy and scipy only).

Scores predicted points sampled at the same atlas points in every frame
against a ground-truth mesh sequence with one vertex order, in the units of
the published tables.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

PCK_THRESHOLDS = np.linspace(0.0, 0.02, 100)  # squared distances
GROSS_ERROR = float(np.sqrt(PCK_THRESHOLDS[-1]))  # errors above this count 0 at every threshold


@dataclass
class Scores:
    """Metrics in the units of the paper's tables (see EVALUATION.md)."""

    sL2: float  # mean Euclidean error x 1e3
    rank: float  # share of closer vertices x 100
    AUC: float  # area under PCK x 100
    CD: float | None  # Chamfer distance x 1e3 (None for methods without a surface)
    pairs: int

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def normalisation(first_frame: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (3,) and scale of a sequence from its first frame's vertices (V, 3):
    centroid to the origin, largest bounding-box side to 1."""
    first = np.asarray(first_frame, dtype=np.float64)
    extent = first.max(axis=0) - first.min(axis=0)
    scale = float(extent.max())
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError("the first frame has zero extent: cannot normalise")
    return first.mean(axis=0), scale


def normalise_vertices(vertices: np.ndarray) -> np.ndarray:
    """(T, V, 3) ground-truth vertices normalised as in EVALUATION.md, float32."""
    centre, scale = normalisation(vertices[0])
    return ((np.asarray(vertices, dtype=np.float64) - centre) / scale).astype(np.float32)


def draw_pairs(n_frames: int, n_pairs: int = 500, seed: int = 0) -> np.ndarray:
    """(n_pairs, 2) frame pairs (A, B), A != B, uniform within the sequence."""
    if n_frames < 2:
        raise ValueError("need at least 2 frames to draw pairs")
    rng = np.random.default_rng(seed)
    a = rng.integers(0, n_frames, size=n_pairs)
    b = (a + rng.integers(1, n_frames, size=n_pairs)) % n_frames
    return np.stack([a, b], axis=1)


def pair_errors(
    gt_b: np.ndarray, predicted_index: np.ndarray, tree_b: cKDTree | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Errors of one pair given the predicted vertex k_p of B for each vertex v.

    Args:
        gt_b: (V, 3) ground-truth vertices of frame B.
        predicted_index: (V,) k_p for each vertex v (whose true match is v).
    Returns:
        distance (V,) Euclidean error, rank (V,) share of B's vertices strictly
        closer to k_gt than k_p is.
    """
    tree_b = tree_b or cKDTree(gt_b)
    error = np.linalg.norm(gt_b[predicted_index] - gt_b, axis=1)
    # Vertices within the error radius of k_gt (strictly closer than k_p).
    radius = np.nextafter(error, 0.0)
    closer = tree_b.query_ball_point(gt_b, r=radius, return_length=True)
    rank = np.where(error > 0, closer, 0) / len(gt_b)
    return error, rank


def atlas_transfer(
    tree_predicted_a: cKDTree, gt_a: np.ndarray, predicted_b: np.ndarray, tree_gt_b: cKDTree
) -> tuple[np.ndarray, np.ndarray]:
    """The protocol's match of each ground-truth vertex of A in frame B through
    the atlas: j (V,) the sample point nearest each vertex of A (a tree over
    predicted A), and k_p (V,) the vertex of B nearest predicted_b[j]."""
    _, j = tree_predicted_a.query(gt_a)
    _, k_p = tree_gt_b.query(predicted_b[j])
    return j, k_p


def pck_auc(errors: np.ndarray) -> float:
    """AUC x 100 of Euclidean errors (V,): the mean over PCK_THRESHOLDS of the
    share of squared errors at or below the threshold."""
    pck = (np.asarray(errors)[None, :] ** 2 <= PCK_THRESHOLDS[:, None]).mean(axis=1)
    return float(pck.mean() * 100)


def _summarise(errors: list[np.ndarray], ranks: list[np.ndarray]) -> tuple[float, float, float]:
    err = np.concatenate(errors)
    return float(err.mean() * 1e3), float(np.concatenate(ranks).mean() * 100), pck_auc(err)


def chamfer_to_vertices(predicted: np.ndarray, gt: np.ndarray) -> float:
    """Symmetric Chamfer distance (sum of mean squared NN distances) of one frame."""
    d_pg, _ = cKDTree(gt).query(predicted)
    d_gp, _ = cKDTree(predicted).query(gt)
    return float((d_pg**2).mean() + (d_gp**2).mean())


def evaluate_atlas(
    predicted: np.ndarray, gt_vertices: np.ndarray, n_pairs: int = 500, seed: int = 0,
    surface: bool = True,
) -> Scores:
    """Score a reconstruction sampled at the same atlas points in every frame.

    Args:
        predicted: (T, M, 3) predicted points, row m the same atlas point in
            every frame, in the normalised coordinates of gt_vertices.
        gt_vertices: (T, V, 3) ground truth, normalised (`normalise_vertices`).
        surface: False for tracked points without a surface (nricp, cc): CD is
            not defined there and is None.
    """
    predicted = np.asarray(predicted, dtype=np.float64)
    gt_vertices = np.asarray(gt_vertices, dtype=np.float64)
    if predicted.ndim != 3 or predicted.shape[2] != 3:
        raise ValueError(f"predicted must be (T, M, 3), got {predicted.shape}")
    if gt_vertices.ndim != 3 or gt_vertices.shape[0] != predicted.shape[0]:
        raise ValueError(
            f"ground truth must be (T, V, 3) with T={predicted.shape[0]}, got {gt_vertices.shape}"
        )
    n_frames = predicted.shape[0]
    pred_trees = [cKDTree(p) for p in predicted]
    gt_trees = [cKDTree(g) for g in gt_vertices]
    errors, ranks = [], []
    for a, b in draw_pairs(n_frames, n_pairs, seed):
        _, k_p = atlas_transfer(pred_trees[a], gt_vertices[a], predicted[b], gt_trees[b])
        error, rank = pair_errors(gt_vertices[b], k_p, gt_trees[b])
        errors.append(error)
        ranks.append(rank)
    s_l2, rank, auc = _summarise(errors, ranks)
    cd = None
    if surface:
        cd = 1e3 * float(np.mean([chamfer_to_vertices(p, g)
                                  for p, g in zip(predicted, gt_vertices, strict=True)]))
    return Scores(sL2=s_l2, rank=rank, AUC=auc, CD=cd, pairs=n_pairs)


def evaluate_matches(
    match, gt_vertices: np.ndarray, n_pairs: int = 500, seed: int = 0
) -> Scores:
    """Score a pair-wise method: `match(a, b, points_a (V, 3)) -> (V, 3)` predicts
    where the ground-truth vertices of frame a land in frame b; each prediction
    is snapped to its nearest ground-truth vertex of b. CD is not defined."""
    gt_vertices = np.asarray(gt_vertices, dtype=np.float64)
    gt_trees = [cKDTree(g) for g in gt_vertices]
    errors, ranks = [], []
    for a, b in draw_pairs(len(gt_vertices), n_pairs, seed):
        _, k_p = gt_trees[b].query(np.asarray(match(int(a), int(b), gt_vertices[a])))
        error, rank = pair_errors(gt_vertices[b], k_p, gt_trees[b])
        errors.append(error)
        ranks.append(rank)
    s_l2, rank, auc = _summarise(errors, ranks)
    return Scores(sL2=s_l2, rank=rank, AUC=auc, CD=None, pairs=n_pairs)


def load_tracks(outdir: str | Path, ground_truth: str | Path
                ) -> tuple[np.ndarray, np.ndarray, bool]:
    """What `score_tracks` needs from a run's output folder and a ground truth.

    Returns the (T, M, 3) points of outdir/reconstruction.npz, the (T, V, 3)
    vertices of the ground-truth NPZ, and whether the reconstruction has a
    surface (the baselines nricp and cc track points and have none). OSError,
    KeyError or ValueError (also when the frame counts differ).
    """
    with np.load(Path(outdir) / "reconstruction.npz") as rec:
        points = rec["points"]
        surface = "uv" in rec.files and "patch" in rec.files
    with np.load(ground_truth) as gt:
        vertices = gt["vertices"]
    if len(vertices) != len(points):
        raise ValueError(f"{len(points)} reconstructed frames but {len(vertices)} "
                         "ground-truth frames")
    return points, vertices, surface


def score_tracks(points: np.ndarray, vertices: np.ndarray, *, surface: bool = True,
                 n_pairs: int = 500, seed: int = 0) -> Scores:
    """`evaluate_atlas` of (T, M, 3) points against (T, V, 3) ground-truth vertices,
    both in the normalisation of the ground truth's first frame."""
    centre, scale = normalisation(vertices[0])
    return evaluate_atlas((points - centre) / scale, (vertices - centre) / scale,
                          n_pairs=n_pairs, seed=seed, surface=surface)
