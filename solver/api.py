"""Run a reconstruction end to end: validate, optimise, sample, write outputs.

The output folder's layout is documented in docs/CONTRACTS.md; everything but
the checkpoint is numpy or JSON, readable without torch.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

import solver
from solver.align import align_sequence
from solver.align import apply as apply_rigid
from solver.config import SolverConfig, effective_iterations, effective_window_end, total_steps
from solver.correspondence import CorrespondenceMaps, project_to_grid, sample_frames
from solver.optimize import Cancelled, Trainer, normalise_frames, resolve_device, resolve_precision
from solver.reconstruction import Reconstruction
from solver.refine import RefineSettings, refine_surface
from solver.sequence import validate_frames

__all__ = ["Cancelled", "PreparedInput", "Progress", "prepare_training", "run_reconstruction"]

OPTIMISING_SHARE = 0.95  # of the overall progress; the rest is sampling and writing
REFINING_SHARE = 0.15  # of OPTIMISING_SHARE, when the run refines (solver.refine)
# A prior for the refinement's time before it starts (for the ETA): seconds per
# step and grid vertex of one frame, measured on one core of a 2-core Xeon.
REFINE_SECONDS_PER_VERTEX_STEP = 1e-6


@dataclass
class Progress:
    """A progress report. fraction is 0..1 of the whole run and never decreases."""

    stage: str  # preparing, optimising, sampling, writing, done
    iteration: int
    total: int
    fraction: float
    losses: dict[str, float] = field(default_factory=dict)
    elapsed_s: float = 0.0
    eta_s: float | None = None


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """write(tmp) then rename onto path: a crash leaves no half file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _save_npz(path: Path, **arrays: np.ndarray) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)

    _atomic_write(path, write)


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)


@dataclass
class PreparedInput:
    """A sequence made ready for `Trainer`: what `run_reconstruction` trains on.

    frames are the kept input (user coordinates, at most max_input_points a
    frame); normalised the same frames centred and scaled (solver.optimize) and
    rigidly pre-aligned (solver.align) when config.align_frames; rotations (T, 3, 3)
    and translations (T, 3) that alignment, or None.
    """

    config: SolverConfig
    device: torch.device
    frames: list[np.ndarray]
    normalised: list[np.ndarray]
    centre: np.ndarray
    scale: float
    rotations: np.ndarray | None
    translations: np.ndarray | None
    notes: list[str]


def prepare_training(
    frames: list[np.ndarray], config: SolverConfig, device: str | None = None
) -> PreparedInput:
    """Seed, resolve the device, precision and step count, subsample, normalise
    and pre-align validated frames (T arrays (N_k, 3)), exactly as
    `run_reconstruction` does before it builds its `Trainer`."""
    dev = resolve_device(device or config.device)
    _seed_everything(config.seed)
    notes: list[str] = []
    precision = resolve_precision(config.precision, dev)
    if precision != config.precision:
        notes.append(f"precision {config.precision}: {precision} on this {dev.type}")
        config = replace(config, precision=precision)
    steps = effective_iterations(config, len(frames))
    if steps != config.iterations:
        notes.append(f"{steps} iterations instead of {config.iterations}: at least "
                     f"{config.iterations_per_frame} per frame for {len(frames)} frames")
        config = replace(config, iterations=steps)
    window_end = effective_window_end(config, len(frames))
    if window_end != config.progressive_end:
        notes.append(f"the window covers all {len(frames)} frames at {window_end:.1%} of the "
                     f"steps: one more frame every {config.progressive_frame_steps} steps")
        config = replace(config, progressive_end=window_end)
    rng = np.random.default_rng(config.seed)
    kept = []
    for k, frame in enumerate(frames):
        if len(frame) > config.max_input_points:
            idx = np.sort(rng.choice(len(frame), config.max_input_points, replace=False))
            frame = frame[idx]
            notes.append(f"frame {k}: subsampled to {config.max_input_points} points")
        kept.append(np.ascontiguousarray(frame, dtype=np.float32))
    frames = kept
    normalised, centre, scale = normalise_frames(frames)
    rotations = translations = None
    if config.align_frames:
        rotations, translations = align_sequence(normalised, seed=config.seed)
        normalised = [apply_rigid(f, r, t).astype(np.float32)
                      for f, r, t in zip(normalised, rotations, translations, strict=True)]
        angle = np.degrees(np.arccos(np.clip((np.trace(rotations, axis1=1, axis2=2) - 1) / 2,
                                             -1, 1))).max()
        notes.append(f"frames rigidly pre-aligned to the middle frame (largest turn "
                     f"{angle:.0f} degrees)")
    return PreparedInput(config, dev, frames, normalised, centre, scale, rotations,
                         translations, notes)


def run_reconstruction(
    frames: list[np.ndarray],
    config: SolverConfig,
    outdir: Path | str,
    *,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    resume: bool = False,
    device: str | None = None,
) -> dict:
    """Reconstruct a sequence and write its outputs to `outdir`.

    Args:
        frames: T arrays (N_k, 3), user coordinates.
        config: from solver.config.make_config.
        outdir: created if missing.
        progress: called with `Progress` every config.log_every iterations.
        should_stop: checked between steps; True writes a checkpoint and
            raises Cancelled.
        resume: continue from outdir/checkpoint.pt when it exists.
        device: overrides config.device.
    Returns:
        The report (also written to outdir/report.json).
    Raises:
        SequenceError: bad input, before any optimisation.
        Cancelled: should_stop returned True.
    """
    if config.method in ("nricp", "cc"):  # baselines without an atlas: solver.baselines.run
        from solver.baselines.run import run_baseline

        return run_baseline(frames, config, outdir, progress=progress, should_stop=should_stop,
                            device=device)
    started = time.monotonic()
    frames = validate_frames(frames)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    prepared = prepare_training(frames, config, device)
    config, frames, normalised = prepared.config, prepared.frames, prepared.normalised
    dev, notes = prepared.device, prepared.notes
    centre, scale = prepared.centre, prepared.scale
    rotations, translations = prepared.rotations, prepared.translations

    refining = config.refine_iterations
    total = total_steps(config, len(frames))  # config.iterations is already effective
    train_share = OPTIMISING_SHARE * (1 - REFINING_SHARE if refining else 1.0)
    refine_prior = (REFINE_SECONDS_PER_VERTEX_STEP * refining * len(frames)
                    * config.n_patches * config.mesh_resolution**2)

    def report_progress(stage: str, iteration: int, fraction: float, losses=None, eta=None):
        if progress is not None:
            progress(Progress(stage, iteration, total, min(fraction, 1.0),
                              losses or {}, time.monotonic() - started, eta))

    report_progress("preparing", 0, 0.0)
    trainer = Trainer(normalised, config, dev)
    checkpoint = outdir / "checkpoint.pt"
    if resume and checkpoint.exists():
        trainer.load(checkpoint)
        notes.append(f"resumed from iteration {trainer.state.iteration}")
    resumed_at = trainer.state.iteration
    resume_clock = time.monotonic()

    def on_log(iteration: int, losses: dict[str, float], elapsed: float) -> None:
        done = iteration - resumed_at
        rate = (time.monotonic() - resume_clock) / max(done, 1)
        eta = rate * (config.iterations - iteration) + refine_prior
        report_progress("optimising", iteration,
                        train_share * iteration / config.iterations, losses, eta)

    _save_npz(outdir / "input.npz", **{f"points_{k}": f for k, f in enumerate(frames)})
    state = trainer.run(on_log=on_log, should_stop=should_stop, checkpoint_path=checkpoint)
    trainer.save(checkpoint)

    report_progress("sampling", state.iteration, train_share)
    recon = Reconstruction(trainer.model, normalised, centre, scale, config, dev,
                           rotations, translations)
    patch_ok = recon.patch_ok()
    if not patch_ok.all():
        notes.append(f"collapsed patches dropped: {np.flatnonzero(~patch_ok).tolist()}")
    grid, uv_axis = recon.surface_grid()
    refinement = None
    if refining:
        _save_npz(outdir / "surface_unrefined.npz", grid=grid, uv_axis=uv_axis,
                  patch_ok=patch_ok)

        def on_refine_log(step: int, losses: dict[str, float], elapsed: float) -> None:
            eta = elapsed / step * (refining - step)
            report_progress("refining", config.iterations + step,
                            train_share + OPTIMISING_SHARE * REFINING_SHARE * step / refining,
                            {f"refine_{k}": v for k, v in losses.items()}, eta)

        settings = RefineSettings(iterations=refining, alpha_metric=config.refine_alpha_metric,
                                  alpha_smooth=config.refine_alpha_smooth)
        refined = refine_surface(grid, frames, patch_ok, scale, settings, seed=config.seed,
                                 on_log=on_refine_log, log_every=config.log_every,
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

    report_progress("writing", total, OPTIMISING_SHARE + 0.04)
    _save_npz(outdir / "reconstruction.npz", points=points, uv=uv, patch=patch)
    _save_npz(outdir / "surface.npz", grid=grid, uv_axis=uv_axis, patch_ok=patch_ok)
    _atomic_write(outdir / "correspondences.npz", lambda tmp: maps.save(tmp))
    report = {
        "tcsr_version": solver.__version__,
        "method": config.method,
        "preset": config.preset,
        "seed": config.seed,
        "config": config.to_dict(),
        "device": str(dev),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "host": platform.node(),
        "frames": len(frames),
        "points_per_frame": [len(f) for f in frames],
        "iterations": state.iteration,
        "optimisation_s": round(state.elapsed_s, 3),
        "encoder_constant_from": state.encoder_constant_from,
        "wall_s": round(time.monotonic() - started, 3),
        "normalisation": {"centre": centre.tolist(), "scale": scale},
        "alignment": None if rotations is None else {
            "rotations": rotations.tolist(), "translations": translations.tolist()},
        "patch_ok": patch_ok.tolist(),
        "history": state.history,
        "refinement": refinement,
        "notes": notes,
    }

    def write_report(tmp: Path) -> None:
        tmp.write_text(json.dumps(report, indent=1))

    _atomic_write(outdir / "report.json", write_report)
    report_progress("done", total, 1.0)
    return report
