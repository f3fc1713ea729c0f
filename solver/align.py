"""Rigid pre-alignment of a sequence: each frame turned into the pose of the
middle frame, so the atlas need not learn the global motion.

numpy and scipy only. A chain of rigid ICPs (point to point, Kabsch) from the
middle frame outwards, each frame started from its neighbour's transform: the
global rotation of a subject that turns round is taken out before the
optimisation and put back on its outputs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation R (3, 3) and translation t (3,) minimising |R s + t - target|^2
    over matched rows of source, target (N, 3)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    cov = (source - mu_s).T @ (target - mu_t)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, mu_t - rot @ mu_s


def rigid_icp(
    source: np.ndarray,
    target: np.ndarray,
    rot: np.ndarray | None = None,
    trans: np.ndarray | None = None,
    iterations: int = 30,
    tree: cKDTree | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Rigid ICP of source (N, 3) onto target (M, 3), started at (rot, trans).

    Symmetric matching (source to target and target to source) so that a
    partial overlap does not pull the fit. Returns R (3, 3), t (3,) and the
    final root-mean-square distance of the matches.
    """
    rot = np.eye(3) if rot is None else rot.copy()
    trans = np.zeros(3) if trans is None else trans.copy()
    tree_t = tree or cKDTree(target)
    rms = np.inf
    for _ in range(iterations):
        moved = source @ rot.T + trans
        d_st, i_st = tree_t.query(moved)
        d_ts, i_ts = cKDTree(moved).query(target)
        src = np.concatenate([source, source[i_ts]])
        dst = np.concatenate([target[i_st], target])
        new_rot, new_trans = kabsch(src, dst)
        new_rms = float(np.sqrt(np.concatenate([d_st, d_ts]) ** 2).mean())
        rot, trans = new_rot, new_trans
        if abs(rms - new_rms) < 1e-7:
            break
        rms = new_rms
    return rot, trans, rms


def align_sequence(
    frames: list[np.ndarray], points: int = 2000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame rigid transforms into the middle frame's pose.

    Args:
        frames: T arrays (N_k, 3).
        points: subsample size used for the ICPs.
    Returns:
        rotations (T, 3, 3) and translations (T, 3): frame k aligned is
        frames[k] @ R_k^T + t_k; the middle frame's transform is the identity.
    """
    rng = np.random.default_rng(seed)
    subs = [f[rng.choice(len(f), min(points, len(f)), replace=False)].astype(np.float64)
            for f in frames]
    n = len(frames)
    middle = n // 2
    rotations = np.tile(np.eye(3), (n, 1, 1))
    translations = np.zeros((n, 3))
    for direction in (1, -1):
        k = middle + direction
        while 0 <= k < n:
            prev = k - direction
            aligned_prev = subs[prev] @ rotations[prev].T + translations[prev]
            rot, trans, _ = rigid_icp(subs[k], aligned_prev, rotations[prev], translations[prev])
            rotations[k], translations[k] = rot, trans
            k += direction
    return rotations, translations


def largest_turn_degrees(rotations: np.ndarray) -> float:
    """The largest angle (degrees) of rotations (T, 3, 3)."""
    cosines = (np.trace(rotations, axis1=1, axis2=2) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cosines, -1, 1))).max())


def apply(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """points (..., 3) @ R^T + t."""
    return points @ rotation.T + translation


def undo(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """The inverse of `apply`: (points - t) @ R."""
    return (points - translation) @ rotation
