"""The atlas methods' pipeline (our, atlasnet, dsr): validate, optimise (with
recovery), refine, sample, write outputs.

The output folder's layout is documented in docs/CONTRACTS.md; everything but
the checkpoint is numpy or JSON, readable without torch.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from solver.align import align_sequence
from solver.align import apply as apply_rigid
from solver.config import SolverConfig, effective_iterations, effective_window_end, total_steps
from solver.correspondence import (
    CorrespondenceMaps,
    project_to_grid,
    sample_frames,
    surface_points,
)
from solver.eta import StepClock
from solver.files import atomic_write, remove
from solver.optimize import Trainer, normalise_frames, resolve_device, resolve_precision
from solver.outputs import Progress, run_facts, save_npz, subsample, write_report
from solver.quality import QualityReport, assess, settings_from, vertex_strain
from solver.reconstruction import Reconstruction
from solver.refine import RefineSettings, refine_surface
from solver.sequence import validate_frames
from solver.uv import dense_uv

__all__ = ["PreparedInput", "prepare_training", "run_atlas"]

OPTIMISING_SHARE = 0.95  # of the overall progress; the rest is sampling and writing
REFINING_SHARE = 0.15  # of OPTIMISING_SHARE, when the run refines (solver.refine)
# A prior for the refinement's time before it starts (for the ETA): seconds per
# step and grid vertex of one frame, measured on one core of a 2-core Xeon.
REFINE_SECONDS_PER_VERTEX_STEP = 1e-6


def refine_seconds_prior(config: SolverConfig, n_frames: int) -> float:
    """The refinement's expected seconds (0 when it is off), before it starts."""
    return (REFINE_SECONDS_PER_VERTEX_STEP * config.refine.steps * n_frames
            * config.model.n_patches * config.outputs.mesh_resolution**2)


def _dense_surface(grid: np.ndarray, patch_ok: np.ndarray, dense: int = 40) -> list[np.ndarray]:
    """T arrays (K dense^2, 3): each frame's kept patches sampled bilinearly on a
    dense x dense grid of the unit square (grid (T, P, R, R, 3))."""
    kept = np.flatnonzero(patch_ok)
    base = dense_uv(dense)
    patches, uvs = np.repeat(kept, len(base)), np.tile(base, (kept.size, 1))
    return [surface_points(g, patches, uvs) for g in grid]


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)


@dataclass
class PreparedInput:
    """A sequence made ready for `Trainer`: what `run_reconstruction` trains on.

    frames are the kept input (user coordinates, at most max_input_points a
    frame); normalised the same frames centred and scaled (solver.optimize) and
    rigidly pre-aligned (solver.align) when config.start.align_frames; rotations (T, 3, 3)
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
    precision = resolve_precision(config.schedule.precision, dev)
    if precision != config.schedule.precision:
        notes.append(f"precision {config.schedule.precision}: {precision} on this {dev.type}")
        config = config.replace({"schedule.precision": precision})
    steps = effective_iterations(config, len(frames))
    if steps != config.schedule.iterations:
        notes.append(f"{steps} iterations instead of {config.schedule.iterations}: at least "
                     f"{config.schedule.iterations_per_frame} per frame for {len(frames)} frames")
        config = config.replace({"schedule.iterations": steps})
    window_end = effective_window_end(config, len(frames))
    if window_end != config.progressive.end:
        notes.append(f"the window covers all {len(frames)} frames at {window_end:.1%} of the "
                     f"steps: one more frame every {config.progressive.frame_steps} steps")
        config = config.replace({"progressive.end": window_end})
    rng = np.random.default_rng(config.seed)
    frames, subsampled = subsample(frames, config.input.max_points, rng)
    notes += subsampled
    normalised, centre, scale = normalise_frames(frames)
    rotations = translations = None
    if config.start.align_frames:
        rotations, translations = align_sequence(normalised, seed=config.seed)
        normalised = [apply_rigid(f, r, t).astype(np.float32)
                      for f, r, t in zip(normalised, rotations, translations, strict=True)]
        angle = np.degrees(np.arccos(np.clip((np.trace(rotations, axis1=1, axis2=2) - 1) / 2,
                                             -1, 1))).max()
        notes.append(f"frames rigidly pre-aligned to the middle frame (largest turn "
                     f"{angle:.0f} degrees)")
    return PreparedInput(config, dev, frames, normalised, centre, scale, rotations,
                         translations, notes)


def attempt_seed(seed: int, attempt: int) -> int:
    """The seed of training attempt `attempt` (0-based) of a run with `seed`: the
    run's own first, then seeds far from any a user would pick next."""
    return seed + 1_000_003 * attempt


@dataclass
class _Attempt:
    """One training attempt: its model and the quality report of its atlas."""

    index: int
    seed: int
    trainer: Trainer
    recon: Reconstruction
    patch_ok: np.ndarray
    quality: QualityReport

    @property
    def verdict(self) -> str:
        return self.quality.verdict

    @property
    def score(self) -> float:
        return self.quality.score


class _Attempts:
    """Training attempts of one run, the best kept by its quality report.

    Attempt 0 trains with config.seed; attempt k > 0 (after a poor report,
    up to config.quality.recovery_attempts) with `seed_of(k)`. outdir/attempts.json
    lists the finished attempts and outdir/best_attempt.pt holds the best
    one's model while another trains, so a resumed run goes on where it was.
    """

    def __init__(self, prepared: PreparedInput, outdir: Path, resume: bool,
                 notes: list[str]) -> None:
        self.prepared = prepared
        self.checkpoint = outdir / "checkpoint.pt"
        self.ledger = outdir / "attempts.json"
        self.best_path = outdir / "best_attempt.pt"
        self.current = 0
        self.best: _Attempt | None = None
        self.log: list[dict] = []
        self.notes = notes  # the run's, appended to
        self.resume = resume
        self.clock: StepClock | None = None  # the current attempt's (set by train)
        if resume and self.ledger.exists():
            self.log = json.loads(self.ledger.read_text())
            self.current = len(self.log)
            best = min(self.log, key=lambda a: a["strain"])
            trainer = self._trainer(best["attempt"] - 1)
            trainer.load(self.best_path)
            self.best = self._judge(best["attempt"] - 1, trainer)

    def seed_of(self, k: int) -> int:
        return attempt_seed(self.prepared.config.seed, k)

    def _trainer(self, k: int) -> Trainer:
        config = self.prepared.config.replace({"seed": self.seed_of(k)})
        _seed_everything(config.seed)
        return Trainer(self.prepared.normalised, config, self.prepared.device)

    def _judge(self, k: int, trainer: Trainer) -> _Attempt:
        p = self.prepared
        recon = Reconstruction(trainer.model, p.normalised, p.centre, p.scale, trainer.config,
                               p.device, p.rotations, p.translations)
        patch_ok = recon.patch_ok()
        points, _, patch = recon.scoring_sample(patch_ok)
        quality, _, _ = assess(points, patch, p.frames, patch_ok=patch_ok,
                               settings=settings_from(p.config))
        return _Attempt(k, trainer.config.seed, trainer, recon, patch_ok, quality)

    def train(self, on_log, should_stop) -> _Attempt:
        """Train attempt `current` (resuming its checkpoint when there is one)
        and judge it; the best so far is kept."""
        k = self.current
        trainer = self._trainer(k)
        if self.resume and self.checkpoint.exists():
            saved = torch.load(self.checkpoint, map_location="cpu", weights_only=False)
            if saved["config"]["seed"] == trainer.config.seed:  # this attempt's own
                trainer.load(self.checkpoint)
                self.notes.append(f"resumed from iteration {trainer.state.iteration}")
        self.clock = StepClock.for_config(trainer.config, start=trainer.state.iteration)
        skipping = trainer.config.schedule.skip_dead_encoder

        def timed(iteration: int, losses: dict[str, float], elapsed: float) -> None:
            encoder_on = skipping and trainer.state.encoder_constant_from is None
            self.clock.tick(iteration, encoder_on=encoder_on)
            on_log(iteration, losses, elapsed)

        trainer.run(on_log=timed, should_stop=should_stop, checkpoint_path=self.checkpoint)
        trainer.save(self.checkpoint)
        outcome = self._judge(k, trainer)
        self.log.append({"attempt": k + 1, "seed": outcome.seed, "verdict": outcome.verdict,
                         "strain": outcome.score,
                         "optimisation_s": round(trainer.state.elapsed_s, 3)})
        if self.best is None or outcome.score < self.best.score:
            self.best = outcome
        return outcome

    def next(self) -> None:
        """Keep the best attempt's model on disk and start the next attempt afresh."""
        assert self.best is not None
        self.best.trainer.save(self.best_path)
        atomic_write(self.ledger, lambda tmp: tmp.write_text(json.dumps(self.log)))
        remove(self.checkpoint)
        self.current += 1

    def finish(self) -> None:
        """The checkpoint becomes the kept attempt's; the ledger goes."""
        assert self.best is not None
        if self.best.index != self.current:
            self.best.trainer.save(self.checkpoint)
        remove(self.ledger)
        remove(self.best_path)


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
    attempts = _Attempts(prepared, outdir, resume, notes)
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
                                  alpha_smooth=config.refine.alpha_smooth)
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

    quality, strain, measured = assess(points, patch, frames, patch_ok=patch_ok,
                                       surface=_dense_surface(grid, patch_ok),
                                       settings=settings_from(config))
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
