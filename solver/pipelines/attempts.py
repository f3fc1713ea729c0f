"""Training attempts of one atlas run: recovery keeps the best by the quality report."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from solver.eta import StepClock
from solver.files import atomic_write, remove
from solver.optimize import Trainer
from solver.pipelines.prepare import PreparedInput, seed_everything
from solver.quality import QualityReport, assess, settings_from
from solver.reconstruction import Reconstruction


def attempt_seed(seed: int, attempt: int) -> int:
    """The seed of training attempt `attempt` (0-based) of a run with `seed`: the
    run's own first, then seeds far from any a user would pick next."""
    return seed + 1_000_003 * attempt


@dataclass
class Attempt:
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


class Attempts:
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
        self.best: Attempt | None = None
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
        seed_everything(config.seed)
        return Trainer(self.prepared.normalised, config, self.prepared.device)

    def _judge(self, k: int, trainer: Trainer) -> Attempt:
        p = self.prepared
        recon = Reconstruction(trainer.model, p.normalised, p.centre, p.scale, trainer.config,
                               p.device, p.rotations, p.translations)
        patch_ok = recon.patch_ok()
        points, _, patch = recon.scoring_sample(patch_ok)
        quality, _, _ = assess(points, patch, p.frames, patch_ok=patch_ok,
                               settings=settings_from(p.config.quality))
        return Attempt(k, trainer.config.seed, trainer, recon, patch_ok, quality)

    def train(self, on_log, should_stop) -> Attempt:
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
