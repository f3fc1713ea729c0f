"""The point-tracking pipeline (nricp, cc): run the method and write its output folder.

The baselines have no atlas and no surface: they predict where points of one
frame land in another. The output folder tracks the points of a reference
frame (config.tracking.reference_frame, -1: the middle one) through every frame, so the
scoring code of the atlas methods applies to it unchanged (row m of every frame
is the same material point):

- `reconstruction.npz`: `points` (T, M, 3) float32, user coordinates: where
  M input points of the reference frame land in each frame; `reference` ()
  int64; `source_index` (M,) int64, their rows in the reference frame's input
  points. No `uv` or `patch`.
- `correspondences.npz`: `offsets` (T+1,) int64; `track` (S,) int64: for each
  input point of frame k (rows offsets[k]:offsets[k+1]) the row m of its
  nearest tracked point in frame k; `distance` (S,) float32 to it (user units).
- `input.npz`: `points_k` (N_k, 3) float32, as for the atlas methods.
- `report.json`: `method`, `config`, `seed`, `device`, `iterations`, `wall_s`,
  `history`, `notes`, and `surface`: false.

There is no surface.npz (no GLB) and no checkpoint (resume starts again).
The benchmark's pair-wise scores (bench/compare.py) call the matchers directly.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from solver.baselines.nricp import NricpMatcher, NricpParams
from solver.config import SolverConfig, with_effective_iterations
from solver.optimize import Cancelled, normalise_frames, resolve_device
from solver.outputs import Progress, run_facts, save_npz, subsample, write_report
from solver.quality import assess, judge_motion, motion_fit, settings_from
from solver.sequence import validate_frames

BASELINES = ("nricp", "cc")


def reference_index(config: SolverConfig, n_frames: int) -> int:
    """The tracked frame: config.tracking.reference_frame, or the middle frame for -1."""
    if config.tracking.reference_frame == -1:
        return n_frames // 2
    if config.tracking.reference_frame >= n_frames:
        raise ValueError(f"parameter 'tracking.reference_frame' is "
                         f"{config.tracking.reference_frame} but the "
                         f"sequence has {n_frames} frames")
    return config.tracking.reference_frame


def nricp_params(config: SolverConfig) -> NricpParams:
    return NricpParams(strategy=config.nricp.strategy, source_points=config.nricp.source_points,
                       k=config.nricp.neighbours, seed=config.seed)


def run_tracking(
    frames: list[np.ndarray],
    config: SolverConfig,
    outdir: Path,
    *,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    resume: bool = False,
    device: str | None = None,
) -> dict:
    """Run config.method ("nricp" or "cc") on frames (T arrays (N_k, 3)) and
    write the folder described in this module's docstring. Returns the report.

    Raises SequenceError for bad input, ValueError for a bad reference frame,
    Cancelled when should_stop() returns True (between frames or steps).
    There is no checkpoint: `resume` starts again.
    """
    if config.method not in BASELINES:
        raise ValueError(f"run_tracking runs {BASELINES}, not {config.method!r}")
    started = time.monotonic()
    frames = validate_frames(frames)
    if len(frames) < 2:
        raise ValueError(f"{config.method} needs at least 2 frames, got {len(frames)}")
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(config.seed)
    frames, notes = subsample(frames, config.input.max_points, rng)
    ref = reference_index(config, len(frames))
    normalised, centre, scale = normalise_frames(frames)
    if config.method == "cc":
        config, steps_note = with_effective_iterations(config, len(frames))
        notes += [steps_note] if steps_note else []
    total = len(frames) + (config.schedule.iterations if config.method == "cc" else 0)

    def report(stage: str, done: int, losses: dict[str, float] | None = None) -> None:
        if progress is not None:
            elapsed = time.monotonic() - started
            eta = elapsed / done * (total - done) if done else None
            progress(Progress(stage, done, total, min(done / total, 1.0), losses or {},
                              elapsed, eta))

    def check_stop(where: str) -> None:
        if should_stop is not None and should_stop():
            raise Cancelled(f"cancelled {where}")

    report("preparing", 0)
    save_npz(outdir / "input.npz", **{f"points_{k}": f for k, f in enumerate(frames)})
    history: list[dict[str, float]] = []
    iterations = 0
    dev, threads = "cpu", None  # nricp: numpy and scipy only
    if config.method == "nricp":
        match = NricpMatcher(normalised, nricp_params(config)).match
    else:
        from solver.baselines.cc import CCTrainer

        torch_device = resolve_device(device or config.device)
        dev = str(torch_device)
        threads = torch.get_num_threads()
        trainer = CCTrainer(normalised, config, torch_device)
        if (note := trainer.prealignment.note()) is not None:
            notes.append(note)
        trainer.run(on_log=lambda it, losses: report("optimising", it, losses),
                    should_stop=should_stop)
        history, iterations, match = trainer.history, trainer.iteration, trainer.match
    n_ref = len(normalised[ref])
    source_index = np.sort(rng.choice(n_ref, min(config.outputs.eval_points, n_ref), replace=False))
    source = normalised[ref][source_index]
    tracks = np.empty((len(frames), len(source), 3), dtype=np.float64)
    for k in range(len(frames)):
        check_stop(f"while tracking frame {k}")
        tracks[k] = match(ref, k, source)
        report("sampling", total - len(frames) + k + 1)
    points = (tracks * scale + centre).astype(np.float32)

    report("writing", total)
    sizes = [len(f) for f in frames]
    track, distance = [], []
    for k, frame in enumerate(frames):
        d, m = cKDTree(points[k]).query(frame)
        track.append(m.astype(np.int64))
        distance.append(d.astype(np.float32))
    save_npz(outdir / "reconstruction.npz", points=points, reference=np.int64(ref),
              source_index=source_index.astype(np.int64))
    save_npz(outdir / "correspondences.npz",
              offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
              track=np.concatenate(track), distance=np.concatenate(distance))
    # Tracked points have no patches: every point is its own, so the strain
    # measures how far each one moves against its neighbours (solver.quality).
    quality, _, _ = assess(points, np.arange(points.shape[1]), frames, surface=list(points),
                           settings=settings_from(config.quality))
    motion = motion_fit(points, ref, frames)
    judge_motion(quality, motion)
    result = {
        **run_facts(config, dev, threads, frames, started),
        "reference_frame": ref,
        "iterations": iterations,
        "normalisation": {"centre": centre.tolist(), "scale": scale},
        "surface": False,
        "history": history,
        "quality": {**quality.as_dict(), "motion": motion, "attempts": [
            {"attempt": 1, "seed": config.seed, "verdict": quality.verdict,
             "strain": quality.score}]},
        "notes": notes,
    }
    write_report(outdir, result)
    report("done", total)
    return result
