"""The training step's loss terms: each one a weight and a function of the step's batch.

A step (solver.optimize.Trainer.step) decodes the atlas of each drawn frame,
then adds weight x term for every term of `build_terms(config)`, in order.
Lengths are normalised units. The equations are in docs/method.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
import torch

from solver.losses import (
    dsr_distortion,
    jump_hinge,
    metric_consistency,
    rigid_target_loss,
)
from solver.nearest import cloud_motion
from solver.rigid import random_rigid

if TYPE_CHECKING:
    from solver.config import SolverConfig
    from solver.optimize import Trainer

JUMP_FACTOR = 3.0  # the jump hinge's allowance: a move beyond this x the clouds' own motion
RIGID_MAX_TRANSLATION = 0.2  # L_rigid's copies move by at most this (normalised units)


@dataclass
class StepBatch:
    """One step's draw and decoding. B = 2 x pairs frames (i0, j0, i1, j1, ...).

    pairs (B/2, 2) frame indices; ids (B,) long; points (B, N, 3) input samples;
    uv (P, n, 2) the UV sample shared by the frames; atlas (B, P n, 3) decoded;
    efg (B, P, k, 3) the metric tensor (E, F, G) on the first k UV points of each
    patch, or None; nearest (B, P n) each atlas point's nearest drawn input
    point; dense (B, P n, 3) its nearest point of the whole cloud, or None.
    """

    pairs: np.ndarray
    ids: torch.Tensor
    points: torch.Tensor
    uv: torch.Tensor
    atlas: torch.Tensor
    efg: torch.Tensor | None
    nearest: torch.Tensor
    dense: torch.Tensor | None


class Term(Protocol):
    """A loss term: its name in the losses, its weight, whether it needs J."""

    name: str
    weight: float
    needs_metric: bool

    def __call__(self, batch: StepBatch, trainer: Trainer) -> torch.Tensor: ...


@dataclass
class JumpTerm:
    """The hinge on a (patch, u, v) moving between a pair's frames further than
    JUMP_FACTOR x the clouds' own motion between them (solver.losses.jump_hinge)."""

    weight: float
    motion_path: np.ndarray  # (T+1,) motion from frame 0 to frame k, summed
    name: str = "jump"
    needs_metric: bool = False

    def __call__(self, batch: StepBatch, trainer: Trainer) -> torch.Tensor:
        path = self.motion_path
        allowance = JUMP_FACTOR * np.abs(path[batch.pairs[:, 1]] - path[batch.pairs[:, 0]])
        return jump_hinge(batch.atlas[0::2], batch.atlas[1::2],
                          torch.as_tensor(allowance, dtype=batch.atlas.dtype,
                                          device=batch.atlas.device))


@dataclass
class MetricTerm:
    """Metric consistency: ||g_i - g_j||_F^2 between a pair's frames."""

    weight: float
    name: str = "metric"
    needs_metric: bool = True

    def __call__(self, batch: StepBatch, trainer: Trainer) -> torch.Tensor:
        return metric_consistency(batch.efg[0::2], batch.efg[1::2])


@dataclass
class DsrTerm:
    """DSR's distortion terms (method dsr)."""

    weight: float
    name: str = "dsr"
    needs_metric: bool = True

    def __call__(self, batch: StepBatch, trainer: Trainer) -> torch.Tensor:
        return dsr_distortion(batch.efg)


@dataclass
class RigidTerm:
    """L_rigid: copies of each drawn cloud moved by a random rigid motion must
    decode to the moved nearest input points of the original atlas."""

    weight: float
    copies: int  # moved copies per frame (the identity excluded)
    name: str = "rigid"
    needs_metric: bool = False

    def __call__(self, batch: StepBatch, trainer: Trainer) -> torch.Tensor:
        points, n_frames = batch.points, batch.points.shape[0]
        rot, trans = random_rigid(n_frames * self.copies, RIGID_MAX_TRANSLATION,
                                  trainer.generator, trainer.device)
        rot = rot.view(n_frames, self.copies, 3, 3)
        trans = trans.view(n_frames, self.copies, 1, 3)
        moved = torch.einsum("bnj,bokj->bonk", points, rot) + trans  # (B, O, N, 3)
        with trainer.low_precision():
            codes = trainer.model.codes(moved.reshape(n_frames * self.copies, -1, 3),
                                        batch.ids.repeat_interleave(self.copies))
            surface, _ = trainer.model.decoder(batch.uv, codes)
        surface = surface.reshape(n_frames, self.copies, -1, 3)
        if batch.dense is not None:
            anchor = batch.dense
        else:
            anchor = torch.gather(points, 1, batch.nearest.unsqueeze(-1).expand(-1, -1, 3))
        target = torch.einsum("bmj,bokj->bomk", anchor.detach(), rot) + trans
        return rigid_target_loss(surface, target)


def build_terms(config: SolverConfig, frames: list[np.ndarray]) -> list[Term]:
    """The terms a run trains with besides Chamfer (weight 1), in the order they
    are added: jump, metric, dsr, rigid. frames: the T normalised (N_k, 3)
    training clouds (the jump hinge measures their motion)."""
    losses = config.losses
    terms: list[Term] = []
    if losses.alpha_jump > 0:
        path = np.concatenate([[0.0], np.cumsum(cloud_motion(frames))])
        terms.append(JumpTerm(losses.alpha_jump, path))
    if losses.alpha_mc > 0:
        terms.append(MetricTerm(losses.alpha_mc))
    if config.method == "dsr":
        terms.append(DsrTerm(losses.alpha_dsr))
    if losses.alpha_rigid > 0 and losses.rigid_copies > 1:
        terms.append(RigidTerm(losses.alpha_rigid, losses.rigid_copies - 1))
    return terms
