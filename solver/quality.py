"""A quality report without ground truth: where a reconstruction is likely wrong.

A reconstruction claims that row m of every frame is the same material point.
When it breaks, a patch slides along the surface onto the wrong part of the
shape (a leg's patch onto the next leg) for a block of frames, while every
frame still fits its cloud. Inside a patch, metric consistency keeps the
material points together; *between* patches nothing does. So the report
watches the seams:

- the seam neighbours of a sample point m are the K sample points of *other*
  patches within `seam_radius` of it in the middle frame (3 sample spacings
  where the sample is sparse) and in at least `seam_persistence` of all
  frames: a hand that touches the hip in the middle frame is not its seam;
- the seam strain of m in frame t is the median over those neighbours n of
  | |x_t(m) - x_t(n)| - d*(m, n) |, with d*(m, n) the median over frames of
  that distance: two points a few millimetres apart on the skin stay about
  that far apart in every frame, unless one of their patches slid;
- a frame's score is the 99th percentile of its points' strain (of a refined
  result, the larger of the refined and the trained atlas's: the refinement
  pulls the seams together and leaves a slid patch where it is); a frame is
  weak (check) or broken (poor) above `frame_check` / `frame_poor`, and the
  run's verdict is its worst frame's.

Lengths are in the evaluation protocol's units (the first cloud's largest
bounding-box side is 1; docs/evaluation.md's gross match is 0.141 away), so the
thresholds carry over between sequences. Coverage (input points far from
the surface) and collapsed patches are reported alongside. numpy and scipy
only, so the service can read what it writes. docs/quality.md has the
validation against ground truth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from solver.config.sections import QualitySection

VERDICTS = ("good", "check", "poor")


@dataclass(frozen=True)
class QualitySettings:
    """How the report measures and judges (protocol units, see above).

    seam_neighbours, seam_radius: K and the radius of the seam neighbourhoods.
    seam_persistence: the share of the frames in which a seam neighbour must
        lie within the radius too (a contact of one moment is not a seam).
    frame_check, frame_poor: a frame's 99th-percentile seam strain from which
        it is weak / broken.
    coverage_distance: an input point farther than this plus 3 times the
        frame's median point-to-surface distance (its noise) from the surface
        is uncovered; coverage_check: the share of a frame's points that may
        be uncovered before the frame is weak.
    """

    seam_neighbours: int = 8
    seam_radius: float = 0.05
    seam_persistence: float = 0.25
    frame_check: float = 0.10
    frame_poor: float = 0.13
    coverage_distance: float = 0.03
    coverage_check: float = 0.02


def settings_from(section: QualitySection) -> QualitySettings:
    """The report's settings with a run's thresholds (its `quality` section)."""
    return QualitySettings(frame_check=section.strain_check, frame_poor=section.strain_poor)


def pair_distances(points: np.ndarray, rows: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(T, R, K) float32 distances in every frame of points (T, M, 3) between
    the sample points `rows` (R,) and their `others` (R, K), a block of frames
    at a time (memory: T R K floats, not three times that)."""
    out = np.empty((len(points), len(rows), others.shape[1]), dtype=np.float32)
    for lo in range(0, len(points), 32):
        block = points[lo:lo + 32]
        out[lo:lo + 32] = np.linalg.norm(block[:, rows, None, :] - block[:, others, :], axis=3)
    return out


def seam_neighbours(points: np.ndarray, patch: np.ndarray, count: int, radius: float,
                    persistence: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Each point's nearest points of other patches (in the middle frame)
    within radius there and in at least `persistence` of the frames; the
    radius is at least 3 times the middle frame's median sample spacing.

    Args:
        points: (T, M, 3) the sample, row m the same material point in every
            frame; patch: (M,) their patch indices.
    Returns:
        neighbours (M, count) int64 (0 where missing) and valid (M, count) bool.
    """
    middle = points[len(points) // 2]
    probe = min(len(middle), 8 * count)
    tree = cKDTree(middle)
    spacing = float(np.median(tree.query(middle, k=2)[0][:, 1]))
    radius = max(radius, 3 * spacing)  # a sparse sample still finds its seams
    dist, idx = tree.query(middle, k=probe)
    ok = (patch[idx] != patch[:, None]) & (dist < radius)
    if persistence > 0:
        step = max(1, 2_000_000 // (len(points) * probe))  # (T, step, probe) distances at once
        for lo in range(0, len(middle), step):
            rows = np.arange(lo, min(lo + step, len(middle)))
            apart = pair_distances(points, rows, idx[rows])
            ok[rows] &= np.quantile(apart, persistence, axis=0) < radius
    order = np.argsort(~ok, axis=1, kind="stable")[:, :count]
    neighbours = np.take_along_axis(idx, order, axis=1)
    valid = np.take_along_axis(ok, order, axis=1)
    return np.where(valid, neighbours, 0), valid


def seam_strain(points: np.ndarray, patch: np.ndarray, unit: float,
                settings: QualitySettings) -> tuple[np.ndarray, np.ndarray]:
    """(T, M) each sample point's seam strain per frame (protocol units) and
    (M,) whether it has seam neighbours at all (0 strain where not).

    Args:
        points: (T, M, 3), row m the same material point in every frame.
        patch: (M,) patch of each row.
        unit: the length that is 1 in protocol units.
    """
    points = np.asarray(points, dtype=np.float64) / unit
    neighbours, valid = seam_neighbours(points, np.asarray(patch), settings.seam_neighbours,
                                        settings.seam_radius, settings.seam_persistence)
    measured = valid.any(axis=1)
    strain = np.zeros(points.shape[:2], dtype=np.float32)
    if not measured.any():
        return strain, measured
    rows = np.flatnonzero(measured)
    nb, ok = neighbours[rows], valid[rows]
    dist = pair_distances(points, rows, nb)
    rest = np.median(dist, axis=0)
    deviation = np.where(ok[None], np.abs(dist - rest[None]), np.nan)
    strain[:, rows] = np.nanmedian(deviation, axis=2)
    return strain, measured


@dataclass
class QualityReport:
    """The verdict, its reasons and per-frame scores (see the module docstring)."""

    verdict: str  # good, check, poor
    reasons: list[str]
    strain: float  # the worst frame's score
    frames: list[dict]  # per frame: strain (99th percentile), uncovered share, verdict
    weak_frames: list[int]
    collapsed_patches: list[int]
    settings: dict

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def score(self) -> float:
        """One number to compare runs of one sequence by (lower is better)."""
        return self.strain


def protocol_unit(clouds: list[np.ndarray]) -> float:
    """The length that is 1 in protocol units: the first cloud's largest
    bounding-box side. ValueError where it is zero."""
    first = np.asarray(clouds[0], dtype=np.float64)
    unit = float((first.max(axis=0) - first.min(axis=0)).max())
    if not np.isfinite(unit) or unit <= 0:
        raise ValueError("the first cloud has zero extent")
    return unit


def coverage(surface: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    """(N,) distance of each cloud point (N, 3) to the nearest surface point (V, 3)."""
    dist, _ = cKDTree(np.asarray(surface, dtype=np.float64)).query(cloud)
    return dist


def assess(
    points: np.ndarray,
    patch: np.ndarray,
    clouds: list[np.ndarray],
    *,
    surface: list[np.ndarray] | None = None,
    patch_ok: np.ndarray | None = None,
    settings: QualitySettings | None = None,
    trained: np.ndarray | None = None,
) -> tuple[QualityReport, np.ndarray, np.ndarray]:
    """Judge a reconstruction from its own outputs and its input.

    Args:
        points: (T, M, 3) the scoring sample (row m the same material point in
            every frame), in the clouds' coordinates.
        patch: (M,) the patch of each row.
        clouds: T input clouds (N_k, 3).
        surface: T arrays (V_k, 3) of points on each frame's surface, dense
            (a few times the clouds' density), for the coverage check; None
            skips it.
        patch_ok: (P,) bool, False for collapsed patches.
        trained: (T,) the frames' scores of the trained atlas where `points`
            is its refinement: a frame scores the larger of the two. The
            refinement pulls the seams together without moving a slid patch
            back, so its seams alone hide a break.
    Returns:
        The report, the strain (T, M) of every sample point and (M,) whether
        it was measured (has seam neighbours).
    """
    settings = settings or QualitySettings()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[0] != len(clouds):
        raise ValueError(f"points must be (T={len(clouds)}, M, 3), got {points.shape}")
    if np.shape(patch) != points.shape[1:2]:
        raise ValueError(f"patch must be ({points.shape[1]},), got {np.shape(patch)}")
    unit = protocol_unit(clouds)
    strain, measured = seam_strain(points, patch, unit, settings)
    per_frame = (np.quantile(strain[:, measured], 0.99, axis=1) if measured.any()
                 else np.zeros(len(points)))
    if trained is not None:
        if np.shape(trained) != (len(points),):
            raise ValueError(f"trained must be ({len(points)},), got {np.shape(trained)}")
        per_frame = np.maximum(per_frame, np.asarray(trained, dtype=np.float64))

    uncovered = np.zeros(len(clouds))
    if surface is not None:
        for t, (surf, cloud) in enumerate(zip(surface, clouds, strict=True)):
            dist = coverage(surf, cloud) / unit
            far = dist > settings.coverage_distance + 3 * np.median(dist)
            uncovered[t] = float(far.mean())

    frames, weak = [], []
    for t in range(len(clouds)):
        level = ("poor" if per_frame[t] >= settings.frame_poor
                 else "check" if per_frame[t] >= settings.frame_check
                 or uncovered[t] >= settings.coverage_check else "good")
        if level != "good":
            weak.append(t)
        frames.append({"frame": t, "strain": round(float(per_frame[t]), 5),
                       "uncovered": round(float(uncovered[t]), 5), "verdict": level})

    broken = [t for t in weak if frames[t]["verdict"] == "poor"]
    strained = [t for t in weak if settings.frame_check <= per_frame[t] < settings.frame_poor]
    holes = [t for t in range(len(clouds)) if uncovered[t] >= settings.coverage_check]
    collapsed = [] if patch_ok is None else np.flatnonzero(~np.asarray(patch_ok)).tolist()
    reasons: list[str] = []
    if broken:
        reasons.append(f"frames {frame_ranges(broken)}: patches slid against their neighbours "
                       f"(seam strain up to {per_frame.max():.3f}); material points there are "
                       f"likely matched to the wrong part of the shape")
    if strained:
        reasons.append(f"frames {frame_ranges(strained)}: patches strained against their "
                       f"neighbours; check the correspondences there")
    if holes:
        reasons.append(f"frames {frame_ranges(holes)}: parts of the input are not covered "
                       f"by the surface (up to {uncovered.max():.1%} of the points)")
    if collapsed:
        reasons.append(f"patches {collapsed} collapsed and were dropped")
    verdict = "poor" if broken else "check" if weak else "good"
    if not reasons:
        reasons.append("every patch moves with its neighbours in every frame, and the surface "
                       "covers the input")
    report = QualityReport(verdict, reasons, round(float(per_frame.max()), 5), frames, weak,
                           collapsed, asdict(settings))
    return report, strain, measured


def frame_ranges(frames: list[int]) -> str:
    """'0-7, 12, 30-34' from sorted frame indices."""
    parts, start = [], None
    for i, t in enumerate(frames):
        if start is None:
            start = t
        if i + 1 == len(frames) or frames[i + 1] != t + 1:
            parts.append(str(start) if start == t else f"{start}-{t}")
            start = None
    return ", ".join(parts)


def vertex_strain(strain: np.ndarray, measured: np.ndarray, patch: np.ndarray, uv: np.ndarray,
                  patch_ok: np.ndarray, resolution: int) -> np.ndarray:
    """The sample's seam strain carried to the surface grids, for colouring.

    Each grid vertex (patch p, u, v) takes the strain of the nearest measured
    sample point of patch p in the unit square (a patch's interior has no
    seam neighbours of its own; it moves with its seams).
    Args:
        strain: (T, M); measured: (M,) bool; patch: (M,); uv: (M, 2).
        patch_ok: (P,) bool; resolution: R of the grids.
    Returns:
        (T, P, R, R) float32, 0 on collapsed patches and patches never measured.
    """
    axis = np.linspace(0.0, 1.0, resolution)
    grid_uv = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    out = np.zeros((strain.shape[0], len(patch_ok), resolution * resolution), dtype=np.float32)
    for p in np.flatnonzero(patch_ok):
        rows = np.flatnonzero((np.asarray(patch) == p) & measured)
        if rows.size:
            _, near = cKDTree(uv[rows]).query(grid_uv)
            out[:, p] = strain[:, rows[near]]
    return out.reshape(strain.shape[0], len(patch_ok), resolution, resolution)


LEARNED_MOTION_RATIO = 0.8  # tracks this close to still points' fit learned no motion


def motion_fit(tracks: np.ndarray, reference: int, clouds: list[np.ndarray]) -> dict:
    """How well tracked points fit the frames, against points that never move.

    A point-tracking method (nricp, cc) claims that tracks[t, m] is where point
    m of the reference frame is in frame t. Wherever the object moved, points
    left where they were in the reference frame lie off frame t's cloud; tracks
    that followed the motion lie on it. If the tracks fit no better than the
    still points, the method returned (nearly) the identity: it learned nothing.

    Args:
        tracks: (T, M, 3) in the clouds' coordinates; tracks[reference] the
            reference frame's own points.
        clouds: T input clouds (N_k, 3).
    Returns:
        {"fit", "still_fit"}: the mean over frames other than the reference of
        the points' mean distance to the frame's cloud (protocol units, as in
        `assess`), for the tracks and for the still points; "ratio" = fit /
        still_fit (None where nothing moved); "learned": ratio < LEARNED_MOTION_RATIO
        (True where nothing moved).
    """
    tracks = np.asarray(tracks, dtype=np.float64)
    if tracks.ndim != 3 or tracks.shape[0] != len(clouds) or tracks.shape[2] != 3:
        raise ValueError(f"tracks must be (T={len(clouds)}, M, 3), got {tracks.shape}")
    unit = protocol_unit(clouds)
    still = tracks[reference]
    fit, still_fit = [], []
    for t, cloud in enumerate(clouds):
        if t == reference:
            continue
        tree = cKDTree(np.asarray(cloud, dtype=np.float64))
        fit.append(float(tree.query(tracks[t])[0].mean()) / unit)
        still_fit.append(float(tree.query(still)[0].mean()) / unit)
    mean_fit = float(np.mean(fit)) if fit else 0.0
    mean_still = float(np.mean(still_fit)) if still_fit else 0.0
    ratio = mean_fit / mean_still if mean_still > 0 else None
    return {"fit": round(mean_fit, 6), "still_fit": round(mean_still, 6),
            "ratio": None if ratio is None else round(ratio, 4),
            "learned": ratio is None or ratio < LEARNED_MOTION_RATIO}


def judge_motion(report: QualityReport, motion: dict) -> None:
    """Make a report poor, with the reason, where motion_fit says nothing was learned."""
    if motion["learned"]:
        return
    reason = (f"the tracked points fit the frames no better than points that do not move "
              f"(mean distance {motion['fit']:.4f} against {motion['still_fit']:.4f}): the "
              f"method learned no motion, and its correspondences are those of the identity")
    if report.verdict == "good":
        report.reasons.clear()  # the 'moves with its neighbours' sentence no longer holds
    report.reasons.insert(0, reason)
    report.verdict = "poor"
