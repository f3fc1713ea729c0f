"""The atlas pipeline's first stage: a validated sequence made ready to train on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from solver.align import align_sequence, largest_turn_degrees
from solver.align import apply as apply_rigid
from solver.config import SolverConfig, effective_window_end, with_effective_iterations
from solver.optimize import normalise_frames, resolve_device, resolve_precision
from solver.outputs import subsample


def seed_everything(seed: int) -> None:
    """Seed torch and numpy's global generators (the model's initialisation draws from them)."""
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
    seed_everything(config.seed)
    notes: list[str] = []
    precision = resolve_precision(config.schedule.precision, dev)
    if precision != config.schedule.precision:
        notes.append(f"precision {config.schedule.precision}: {precision} on this {dev.type}")
        config = config.replace({"schedule.precision": precision})
    config, steps_note = with_effective_iterations(config, len(frames))
    notes += [steps_note] if steps_note else []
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
        notes.append(f"frames rigidly pre-aligned to the middle frame (largest turn "
                     f"{largest_turn_degrees(rotations):.0f} degrees)")
    return PreparedInput(config, dev, frames, normalised, centre, scale, rotations,
                         translations, notes)
