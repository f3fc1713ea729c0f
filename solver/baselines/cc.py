"""Cycle-consistent deformation (the CC baseline; Groueix et al., "Unsupervised
Cycle-Consistent Deformation for Shape Matching", SGP 2019).

A network deforms the points of one frame towards another: a PointNet encodes
each frame into a code, and an MLP maps (point, source code, target code) to a
displacement. The point enters through random Fourier features (Tancik et al.,
NeurIPS 2020): as 3 coordinates beside 512 code entries, it moves the first
layer's units too little for the field to differ between a leg and the body,
and the network learns one motion for the whole frame.

It is trained on the sequence's own frames, over random frame triplets
(A, B, C), with
- Chamfer: each leg A->B, B->C, C->A of the cycle lands on its target frame;
- cycle consistency: A->B->C->A and A->B->A bring every point back to where
  it started (squared distance).
Correspondence A->B: deform A's points with the (A, B) codes and take the
nearest points of B (the protocol snaps to B's vertices). With cc.window set
(3 in the method's defaults, wider on long sequences: cc.hops), triplets are
drawn within that many frames and a far pair is chained through the frames
between. With cc.prealign, the frames are first moved rigidly into the middle
frame's pose (solver.align; "auto": where that brings them much closer to
it), and the deformed points moved back.

Lengths are in normalised units (frame 0's largest bounding-box side is 1).
Runs on CPU or CUDA (`device`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from solver.align import align_sequence, largest_turn_degrees
from solver.align import apply as apply_rigid
from solver.align import undo as undo_rigid
from solver.config import SolverConfig
from solver.losses import chamfer
from solver.model import PointNetEncoder
from solver.nearest import FrameNeighbours
from solver.optimize import Cancelled

# The per-frame code offsets start apart (normal, this standard deviation), so
# the decoder can tell the frames of one sequence apart from the first step:
# PointNet's codes of one sequence's frames differ by about 2e-4 (walking_cat).
OFFSET_STD = 0.1
# The decoder's units leak (slope 0.01 below zero): with plain ReLUs, every
# unit of the last hidden layer died within 300 steps on ama_crane, and the
# field was one translation a frame.
LEAK = 0.01


def fourier_features(points: torch.Tensor, frequencies: torch.Tensor) -> torch.Tensor:
    """points (..., 3), frequencies (3, F) in cycles per unit length ->
    (..., 3 + 2F): the points, then sin and cos of 2 pi points @ frequencies."""
    if points.shape[-1] != 3 or frequencies.ndim != 2 or frequencies.shape[0] != 3:
        raise ValueError(f"need points (..., 3) and frequencies (3, F), got "
                         f"{tuple(points.shape)} and {tuple(frequencies.shape)}")
    phase = 2 * torch.pi * points @ frequencies
    return torch.cat([points, torch.sin(phase), torch.cos(phase)], dim=-1)


class DeformationNet(nn.Module):
    """forward(points (B, N, 3), source (B, C), target (B, C)) -> (B, N, 3).

    `frame_codes(clouds (B, N, 3), frames (B,))` gives the codes: PointNet's, plus
    a learned offset per frame when n_frames > 0 (see CCTrainer). With
    n_fourier > 0 the decoder sees each point's Fourier features
    (`fourier_features`, frequencies drawn normal with std fourier_scale cycles
    per unit length, fixed); with 0, its coordinates only.
    """

    def __init__(self, code_size: int, encoder_widths: tuple[int, ...],
                 decoder_widths: tuple[int, ...], n_frames: int = 0, n_fourier: int = 0,
                 fourier_scale: float = 1.0) -> None:
        super().__init__()
        self.encoder = PointNetEncoder(encoder_widths, code_size)
        self.frame_offsets = nn.Parameter(torch.randn(n_frames, code_size) * OFFSET_STD)
        self.register_buffer("frequencies", torch.randn(3, n_fourier) * fourier_scale)
        layers: list[nn.Module] = []
        last = 3 + 2 * n_fourier + 2 * code_size
        for width in decoder_widths:
            layers += [nn.Linear(last, width), nn.LeakyReLU(LEAK)]
            last = width
        out = nn.Linear(last, 3)
        nn.init.zeros_(out.weight)  # start from the identity deformation
        nn.init.zeros_(out.bias)
        self.decoder = nn.Sequential(*layers, out)

    def frame_codes(self, clouds: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
        """(B, C) codes of clouds (B, N, 3), which are the frames (B,) int64."""
        codes = self.encoder(clouds)
        if self.frame_offsets.shape[0]:
            codes = codes + self.frame_offsets[frames]
        return codes

    def forward(self, points: torch.Tensor, source: torch.Tensor,
                target: torch.Tensor) -> torch.Tensor:
        n = points.shape[1]
        codes = torch.cat([source, target], dim=1).unsqueeze(1).expand(-1, n, -1)
        where = fourier_features(points, self.frequencies)  # the points alone for F = 0
        return points + self.decoder(torch.cat([where, codes], dim=2))


def random_triplets(n_frames: int, count: int, rng: np.random.Generator,
                    window: int = 0) -> np.ndarray:
    """(count, 3) triplets of distinct frames, all within `window` frames of each
    other (0: any frames); pairs (a, b, a) where fewer than 3 frames are in reach."""
    if n_frames < 2:
        raise ValueError("cc needs at least 2 frames")
    reach = n_frames - 1 if window <= 0 else min(window, n_frames - 1)
    out = np.empty((count, 3), dtype=np.int64)
    for row in range(count):
        lo = int(rng.integers(0, n_frames - reach))  # a span of reach + 1 frames
        span = np.arange(lo, lo + reach + 1)
        if len(span) < 3:
            a, b = rng.permutation(span)
            out[row] = (a, b, a)
        else:
            out[row] = rng.choice(span, 3, replace=False)
    return out


# cc.prealign "auto" aligns the frames rigidly where that brings them, by mean
# Chamfer distance to the middle frame, below this share of their unaligned
# distance. It brought ama_crane, elastic_cow, dance, chicken_crossing and the
# rotated cat to 0.04-0.26, walking_cat and kangaroo to 0.98-1.01; on kangaroo,
# whose motion has no rigid part, the alignment cost CC 23 AUC points (54.47
# against 77.75).
AUTO_ALIGN_RATIO = 0.5


@dataclass(frozen=True)
class Prealignment:
    """How the frames are moved before training: frame k is trained on as
    frames[k] @ rotations[k]^T + translations[k] (solver.align.apply)."""

    rotations: np.ndarray  # (T, 3, 3)
    translations: np.ndarray  # (T, 3), normalised units
    aligned: bool
    ratio: float | None = None  # "auto": distance to the middle frame, aligned / unaligned

    def note(self) -> str | None:
        """One line for the run's notes, or None where nothing was tried."""
        why = "" if self.ratio is None else (
            f"; that brings them to {self.ratio:.2f} of their Chamfer distance to the middle "
            f"frame")
        if self.aligned:
            return (f"frames rigidly pre-aligned to the middle frame before training (largest "
                    f"turn {largest_turn_degrees(self.rotations):.0f} degrees{why})")
        if self.ratio is not None:
            return (f"frames not pre-aligned: a rigid alignment brings them only to "
                    f"{self.ratio:.2f} of their Chamfer distance to the middle frame (auto "
                    f"aligns below {AUTO_ALIGN_RATIO})")
        return None


def distance_to_middle(samples: list[np.ndarray], rotations: np.ndarray,
                       translations: np.ndarray) -> float:
    """Mean symmetric Chamfer distance (normalised units, not squared) between
    each frame's sample (M_k, 3), moved by (rotations (T, 3, 3), translations
    (T, 3)), and the moved middle frame's."""
    moved = [apply_rigid(f, r, t) for f, r, t in zip(samples, rotations, translations,
                                                     strict=True)]
    middle = moved[len(moved) // 2]
    tree = cKDTree(middle)
    return float(np.mean([tree.query(m)[0].mean() + cKDTree(m).query(middle)[0].mean()
                          for m in moved]))


def prealignment(frames: list[np.ndarray], how: str, seed: int = 0) -> Prealignment:
    """How frames (T arrays (N_k, 3)) are moved before training: not at all
    (how="none"), into the middle frame's pose by chained rigid ICPs ("rigid",
    solver.align), or rigidly where that brings the frames below
    AUTO_ALIGN_RATIO of their distance to the middle frame ("auto")."""
    if how not in ("none", "rigid", "auto"):
        raise ValueError(f"prealign is none, rigid or auto, not {how!r}")
    n = len(frames)
    still = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
    if how == "none":
        return Prealignment(*still, aligned=False)
    rotations, translations = align_sequence(frames, seed=seed)
    if how == "rigid":
        return Prealignment(rotations, translations, aligned=True)
    rng = np.random.default_rng(seed)  # 2,000 points a frame
    samples = [f[rng.choice(len(f), min(2000, len(f)), replace=False)] for f in frames]
    ratio = (distance_to_middle(samples, rotations, translations)
             / max(distance_to_middle(samples, *still), 1e-12))
    if ratio < AUTO_ALIGN_RATIO:
        return Prealignment(rotations, translations, aligned=True, ratio=ratio)
    return Prealignment(*still, aligned=False, ratio=ratio)


def effective_window(window: int, hops: int, n_frames: int) -> int:
    """The window a run on n_frames frames trains with: `window`, widened to
    ceil((n_frames - 1) / hops) where hops > 0 and that is wider; 0 stays 0 (any triplet)."""
    if window <= 0 or hops <= 0:
        return window
    return max(window, -(-(n_frames - 1) // hops))


def chain(a: int, b: int, hop: int) -> list[int]:
    """Frames from a to b (both included) in steps of at most hop frames (0: one step)."""
    if hop <= 0 or abs(b - a) <= hop:
        return [a, b]
    step = hop if b > a else -hop
    return [*range(a, b, step), b]


def cc_losses(net: DeformationNet, x: torch.Tensor, frames: torch.Tensor,
              alpha_cycle: float, neighbours: FrameNeighbours | None = None
              ) -> dict[str, torch.Tensor]:
    """Losses of a batch of triplets x (B, 3, N, 3): the points of frames (B, 3)
    (frames A, B, C of each triplet). With `neighbours`, each leg's deformed
    points look their nearest target points up in the target frame's whole cloud
    (solver.nearest: no sampling noise floor), not in the drawn sample."""
    b, _, n, _ = x.shape
    codes = net.frame_codes(x.reshape(b * 3, n, 3), frames.reshape(-1)).reshape(b, 3, -1)
    xa, xb, xc = x[:, 0], x[:, 1], x[:, 2]
    ca, cb, cc_ = codes[:, 0], codes[:, 1], codes[:, 2]
    y_ab = net(xa, ca, cb)
    y_abc = net(y_ab, cb, cc_)
    y_abca = net(y_abc, cc_, ca)
    y_aba = net(y_ab, cb, ca)

    def leg(y: torch.Tensor, target: torch.Tensor, target_frames: torch.Tensor) -> torch.Tensor:
        dense = None if neighbours is None else neighbours.nearest(y, target_frames.cpu().numpy())
        return chamfer(y, target, dense)[0]

    cd = (leg(y_ab, xb, frames[:, 1]) + leg(y_abc, xc, frames[:, 2])
          + leg(y_abca, xa, frames[:, 0])).mean()
    cycle = ((y_abca - xa).pow(2).sum(-1).mean() + (y_aba - xa).pow(2).sum(-1).mean())
    return {"total": cd + alpha_cycle * cycle, "chamfer": cd, "cycle": cycle}


class CCTrainer:
    """Optimises a DeformationNet on one sequence of normalised frames (N_k, 3)."""

    def __init__(self, frames: list[np.ndarray], config: SolverConfig, device: torch.device):
        if len(frames) < 2:
            raise ValueError("cc needs at least 2 frames")
        self.config, self.device = config, device
        self.prealignment = prealignment(frames, config.cc.prealign, config.seed)
        moves = zip(self.prealignment.rotations, self.prealignment.translations, strict=True)
        self.frames = [torch.as_tensor(apply_rigid(f, r, t), dtype=torch.float32, device=device)
                       for f, (r, t) in zip(frames, moves, strict=True)]
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        model = config.model
        self.net = DeformationNet(model.code_size, model.encoder_widths, model.decoder_widths,
                                  n_frames=len(frames) if model.frame_offsets else 0,
                                  n_fourier=config.cc.fourier_features,
                                  fourier_scale=config.cc.fourier_scale).to(device)
        self.optimiser = torch.optim.Adam(self.net.parameters(), lr=config.schedule.learning_rate)
        self.neighbours = FrameNeighbours(self.frames) if config.sampling.dense_nearest else None
        self.window = effective_window(config.cc.window, config.cc.hops, len(frames))
        self.iteration = 0
        self.history: list[dict[str, float]] = []
        self._codes: torch.Tensor | None = None

    def learning_rate(self, iteration: int) -> float:
        schedule = self.config.schedule
        drops = sum(iteration >= f * schedule.iterations for f in schedule.lr_drops)
        return schedule.learning_rate * 0.1**drops

    def _draw(self, frame: int) -> torch.Tensor:
        cloud = self.frames[frame]
        idx = self.rng.integers(0, len(cloud), size=self.config.sampling.points_per_frame)
        return cloud[torch.as_tensor(idx, device=self.device)]

    def step(self) -> dict[str, float]:
        """One Adam step on config.sampling.pairs_per_step random triplets."""
        for group in self.optimiser.param_groups:
            group["lr"] = self.learning_rate(self.iteration)
        triplets = random_triplets(len(self.frames), self.config.sampling.pairs_per_step, self.rng,
                                   self.window)
        x = torch.stack([torch.stack([self._draw(int(f)) for f in t]) for t in triplets])
        ids = torch.as_tensor(triplets, dtype=torch.int64, device=self.device)
        losses = cc_losses(self.net, x, ids, self.config.cc.alpha_cycle, self.neighbours)
        self.optimiser.zero_grad(set_to_none=True)
        losses["total"].backward()
        self.optimiser.step()
        self.iteration += 1
        self._codes = None
        return {k: float(v.detach()) for k, v in losses.items()}

    def run(self, on_log: Callable[[int, dict[str, float]], None] | None = None,
            should_stop: Callable[[], bool] | None = None) -> None:
        """Steps up to config.schedule.iterations; Cancelled when should_stop() is True."""
        started = time.monotonic()
        self.net.train()
        while self.iteration < self.config.schedule.iterations:
            if should_stop is not None and should_stop():
                raise Cancelled(f"cancelled at iteration {self.iteration}")
            losses = self.step()
            if self.iteration % self.config.outputs.log_every == 0 or \
                    self.iteration == self.config.schedule.iterations:
                self.history.append({"iteration": self.iteration,
                                     "elapsed_s": time.monotonic() - started, **losses})
                if on_log is not None:
                    on_log(self.iteration, losses)

    @torch.no_grad()
    def codes(self) -> torch.Tensor:
        """(T, C) code of every frame from a fixed sample of its points."""
        if self._codes is None:
            self.net.eval()
            rng = np.random.default_rng(self.config.seed + 1)
            n = min(self.config.sampling.points_per_frame * 4, min(len(f) for f in self.frames))
            sample = torch.stack([f[torch.as_tensor(rng.choice(len(f), n, replace=False),
                                                    device=self.device)] for f in self.frames])
            self._codes = self.net.frame_codes(
                sample, torch.arange(len(self.frames), device=self.device))
        return self._codes

    @torch.no_grad()
    def deform(self, a: int, b: int, points: np.ndarray, chunk: int = 20_000) -> np.ndarray:
        """points (Q, 3) of frame a deformed towards frame b: (Q, 3) float64.
        With a window, through the frames between, at most `window` frames a
        step (the pairs it was trained on)."""
        codes = self.codes()
        out = []
        rotations, translations = self.prealignment.rotations, self.prealignment.translations
        moved = apply_rigid(np.asarray(points, dtype=np.float64), rotations[a], translations[a])
        pts = torch.as_tensor(moved, dtype=torch.float32, device=self.device)
        frames = chain(a, b, self.window)
        for lo in range(0, len(pts), chunk):
            part = pts[lo:lo + chunk].unsqueeze(0)
            for s, t in pairwise(frames):
                part = self.net(part, codes[s:s + 1], codes[t:t + 1])
            out.append(part[0])
        return undo_rigid(torch.cat(out).double().cpu().numpy(), rotations[b], translations[b])

    def match(self, a: int, b: int, points_a: np.ndarray) -> np.ndarray:
        """Where points_a (Q, 3) of frame a land in frame b (the protocol's `match`)."""
        if a == b:
            return np.asarray(points_a, dtype=np.float64).copy()
        return self.deform(a, b, points_a)
