"""Run a reconstruction end to end: the entry point of the CLI, the worker and
the benchmarks. The method's pipeline (solver.methods) validates, optimises and
writes the output folder (docs/CONTRACTS.md)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from solver.config import SolverConfig
from solver.methods import method
from solver.optimize import Cancelled
from solver.outputs import Progress
from solver.pipelines.atlas import run_atlas
from solver.pipelines.tracking import run_tracking

PIPELINES = {"atlas": run_atlas, "tracking": run_tracking}  # solver.methods names them

__all__ = ["Cancelled", "Progress", "run_reconstruction"]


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
    """Reconstruct a sequence with config.method and write its outputs to `outdir`.

    Args:
        frames: T arrays (N_k, 3), user coordinates.
        config: from solver.config.make_config.
        outdir: created if missing.
        progress: called with `Progress` every config.outputs.log_every steps.
        should_stop: checked between steps; True writes a checkpoint (where the
            method has one) and raises Cancelled.
        resume: continue from outdir/checkpoint.pt when it exists (atlas methods).
        device: overrides config.device.
    Returns:
        The report (also written to outdir/report.json).
    Raises:
        SequenceError: bad input, before any optimisation.
        Cancelled: should_stop returned True.
    """
    pipeline = PIPELINES[method(config.method).pipeline]
    return pipeline(frames, config, Path(outdir), progress=progress, should_stop=should_stop,
                    resume=resume, device=device)
