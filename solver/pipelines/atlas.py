"""The atlas methods' pipeline (our, atlasnet, dsr): validate, optimise (with
recovery), refine, sample, write outputs.

The output folder's layout is documented in docs/CONTRACTS.md; everything but
the checkpoint is numpy or JSON, readable without torch.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from solver.config import SolverConfig, total_steps
from solver.correspondence import (
    CorrespondenceMaps,
    project_to_grid,
    sample_frames,
    surface_points,
)
from solver.files import atomic_write
from solver.outputs import Progress, run_facts, save_npz, write_report
from solver.pipelines.attempts import Attempts
from solver.pipelines.prepare import prepare_training
from solver.quality import assess, settings_from, vertex_strain
from solver.refine import RefineSettings, refine_surface
from solver.sequence import validate_frames
from solver.uv import dense_uv

__all__ = ["refine_seconds_prior", "run_atlas"]

OPTIMISING_SHARE = 0.95  # of the overall progress; the rest is sampling and writing
REFINING_SHARE = 0.15  # of OPTIMISING_SHARE, when the run refines (solver.refine)
# A prior for the refinement's time before it starts (for the ETA): seconds per
# step and grid vertex of one frame, measured on one core of a 2-core machine
# with another run on the other: the fit and the metric, and the rigidity term.
REFINE_SECONDS_PER_VERTEX_STEP = 1e-6
ARAP_SECONDS_PER_VERTEX_STEP = 1.6e-6


def refine_seconds_prior(config: SolverConfig, n_frames: int) -> float:
    """The refinement's expected seconds (0 when it is off), before it starts."""
    per_step = REFINE_SECONDS_PER_VERTEX_STEP \
        + (ARAP_SECONDS_PER_VERTEX_STEP if config.refine.alpha_arap > 0 else 0.0)
    return (per_step * config.refine.steps * n_frames
            * config.model.n_patches * config.outputs.mesh_resolution**2)


def _dense_surface(grid: np.ndarray, patch_ok: np.ndarray, dense: int = 40) -> list[np.ndarray]:
    """T arrays (K dense^2, 3): each frame's kept patches sampled bilinearly on a
    dense x dense grid of the unit square (grid (T, P, R, R, 3))."""
    kept = np.flatnonzero(patch_ok)
    base = dense_uv(dense)
    patches, uvs = np.repeat(kept, len(base)), np.tile(base, (kept.size, 1))
    return [surface_points(g, patches, uvs) for g in grid]


def run_atlas(
    frames: list[np.ndarray],
    config: SolverConfig,
    outdir: Path,
    *,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    resume: bool = False,
    device: str | None = None,
) -> dict:
    """Run an atlas method; the arguments and the report of solver.run.run_reconstruction."""
    started = time.monotonic()
    frames = validate_frames(frames)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    prepared = prepare_training(frames, config, device)
    config, frames, normalised = prepared.config, prepared.frames, prepared.normalised
    dev, notes = prepared.device, prepared.notes
    centre, scale = prepared.centre, prepared.scale
    rotations, translations = prepared.rotations, prepared.translations

    refining = config.refine.steps
    train_share = OPTIMISING_SHARE * (1 - REFINING_SHARE if refining else 1.0)
    refine_prior = refine_seconds_prior(config, len(frames))

    steps = config.schedule.iterations  # of one attempt (already effective)
    # Attempt k (a restart after a poor quality report) is reported after the
    # earlier attempts' steps; its fraction of the progress fills what is left.
    offset, span, total = 0.0, 1.0, total_steps(config, len(frames))  # set per attempt

    def report_progress(stage: str, iteration: int, fraction: float, losses=None, eta=None):
        if progress is not None:
            progress(Progress(stage, iteration, total, min(offset + span * fraction, 1.0),
                              losses or {}, time.monotonic() - started, eta))

    report_progress("preparing", 0, 0.0)
    save_npz(outdir / "input.npz", **{f"points_{k}": f for k, f in enumerate(frames)})
    attempts = Attempts(prepared, outdir, resume, notes)
    while True:
        k = attempts.current
        # Each attempt's training takes train_share of what the earlier ones left.
        offset = 1.0 - (1.0 - train_share) ** k
        span, total = 1.0 - offset, total_steps(config, len(frames)) + k * steps

        def on_log(iteration: int, losses: dict[str, float], elapsed: float, k: int = k) -> None:
            left = attempts.clock.eta() if attempts.clock else None  # ticked by the attempt
            eta = None if left is None else left + refine_prior
            report_progress("optimising", k * steps + iteration,
                            train_share * iteration / steps, losses, eta)

        outcome = attempts.train(on_log, should_stop)
        if outcome.verdict != "poor" or k >= config.quality.recovery_attempts:
            break
        notes.append(f"attempt {k + 1} (seed {outcome.seed}) judged poor by its quality report "
                     f"(seam strain {outcome.score:.3f}): trained again from seed "
                     f"{attempts.seed_of(k + 1)}")
        attempts.next()
    best = attempts.best
    if attempts.current > 0:
        notes.append(f"kept attempt {best.index + 1} of {attempts.current + 1} (seed {best.seed}), "
                     f"the best by its quality report")
    trainer, recon, patch_ok = best.trainer, best.recon, best.patch_ok
    state = trainer.state
    attempts.finish()
    done_steps = (attempts.current + 1) * steps

    report_progress("sampling", done_steps, train_share)
    if not patch_ok.all():
        notes.append(f"collapsed patches dropped: {np.flatnonzero(~patch_ok).tolist()}")
    grid, uv_axis = recon.surface_grid()
    refinement = None
    if refining:
        save_npz(outdir / "surface_unrefined.npz", grid=grid, uv_axis=uv_axis,
                  patch_ok=patch_ok)

        def on_refine_log(step: int, losses: dict[str, float], elapsed: float) -> None:
            eta = elapsed / step * (refining - step)
            report_progress("refining", done_steps + step,
                            train_share + OPTIMISING_SHARE * REFINING_SHARE * step / refining,
                            {f"refine_{k}": v for k, v in losses.items()}, eta)

        settings = RefineSettings(iterations=refining, alpha_metric=config.refine.alpha_metric,
                                  alpha_smooth=config.refine.alpha_smooth,
                                  alpha_arap=config.refine.alpha_arap,
                                  arap_radius=config.refine.arap_radius)
        refined = refine_surface(grid, frames, patch_ok, scale, settings, seed=config.seed,
                                 on_log=on_refine_log, log_every=config.outputs.log_every,
                                 should_stop=should_stop)
        grid = refined.grid
        uv, patch = recon.scoring_uv(patch_ok)
        points = sample_frames(grid, patch, uv)
        maps = CorrespondenceMaps.from_frames(
            [project_to_grid(grid[k], patch_ok, frames[k]) for k in range(len(frames))])
        refinement = {"iterations": refining, "wall_s": round(refined.wall_s, 3),
                      "history": refined.history}
    else:
        points, uv, patch = recon.scoring_sample(patch_ok)
        maps = CorrespondenceMaps.from_frames(
            [recon.project(k, normalised[k], patch_ok) for k in range(len(frames))]
        )

    trained = np.array([f["strain"] for f in best.quality.frames]) if refining else None
    quality, strain, measured = assess(points, patch, frames, patch_ok=patch_ok,
                                       surface=_dense_surface(grid, patch_ok),
                                       settings=settings_from(config.quality), trained=trained)
    per_vertex = vertex_strain(strain, measured, patch, uv, patch_ok, grid.shape[2])

    report_progress("writing", total, OPTIMISING_SHARE + 0.04)
    save_npz(outdir / "quality.npz", strain=per_vertex,
              frame_strain=np.array([f["strain"] for f in quality.frames], dtype=np.float32),
              frame_check=np.float32(quality.settings["frame_check"]),
              frame_poor=np.float32(quality.settings["frame_poor"]))
    save_npz(outdir / "reconstruction.npz", points=points, uv=uv, patch=patch)
    save_npz(outdir / "surface.npz", grid=grid, uv_axis=uv_axis, patch_ok=patch_ok)
    atomic_write(outdir / "correspondences.npz", lambda tmp: maps.save(tmp))
    report = {
        **run_facts(config, str(dev), torch.get_num_threads(), frames, started),
        "torch": torch.__version__,
        "iterations": state.iteration,
        "optimisation_s": round(state.elapsed_s, 3),
        "encoder_constant_from": state.encoder_constant_from,
        "normalisation": {"centre": centre.tolist(), "scale": scale},
        "alignment": None if rotations is None else {
            "rotations": rotations.tolist(), "translations": translations.tolist()},
        "patch_ok": patch_ok.tolist(),
        "history": state.history,
        "refinement": refinement,
        "quality": {**quality.as_dict(), "attempts": attempts.log},
        "notes": notes,
    }
    write_report(outdir, report)
    report_progress("done", total, 1.0)
    return report
