"""Cycle-consistent deformation (the CC baseline; Groueix et al., "Unsupervised
Cycle-Consistent Deformation for Shape Matching", SGP 2019).

A network deforms the points of one frame towards another: a PointNet encodes
each frame into a code, and an MLP maps (point, source code, target code) to a
displacement. It is trained on the sequence's own frames, over random frame
triplets (A, B, C), with
- Chamfer: each leg A->B, B->C, C->A of the cycle lands on its target frame;
- cycle consistency: A->B->C->A and A->B->A bring every point back to where
  it started (squared distance).
Correspondence A->B: deform A's points with the (A, B) codes and take the
nearest points of B (the protocol snaps to B's vertices).

Lengths are in normalised units (frame 0's largest bounding-box side is 1).
Runs on CPU or CUDA (`device`).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from solver.config import SolverConfig
from solver.losses import chamfer
from solver.model import PointNetEncoder
from solver.optimize import Cancelled


class DeformationNet(nn.Module):
    """forward(points (B, N, 3), source (B, C), target (B, C)) -> (B, N, 3)."""

    def __init__(self, code_size: int, encoder_widths: tuple[int, ...],
                 decoder_widths: tuple[int, ...]) -> None:
        super().__init__()
        self.encoder = PointNetEncoder(encoder_widths, code_size)
        layers: list[nn.Module] = []
        last = 3 + 2 * code_size
        for width in decoder_widths:
            layers += [nn.Linear(last, width), nn.ReLU()]
            last = width
        out = nn.Linear(last, 3)
        nn.init.zeros_(out.weight)  # start from the identity deformation
        nn.init.zeros_(out.bias)
        self.decoder = nn.Sequential(*layers, out)

    def forward(self, points: torch.Tensor, source: torch.Tensor,
                target: torch.Tensor) -> torch.Tensor:
        n = points.shape[1]
        codes = torch.cat([source, target], dim=1).unsqueeze(1).expand(-1, n, -1)
        return points + self.decoder(torch.cat([points, codes], dim=2))


def random_triplets(n_frames: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) triplets of distinct frames (pairs (a, b, a) when only 2 frames)."""
    if n_frames < 2:
        raise ValueError("cc needs at least 2 frames")
    if n_frames == 2:
        a = rng.integers(0, 2, size=count)
        return np.stack([a, 1 - a, a], axis=1)
    return np.stack([rng.choice(n_frames, 3, replace=False) for _ in range(count)])


def cc_losses(net: DeformationNet, x: torch.Tensor, alpha_cycle: float) -> dict[str, torch.Tensor]:
    """Losses of a batch of triplets x (B, 3, N, 3) (frames A, B, C of each triplet)."""
    b, _, n, _ = x.shape
    codes = net.encoder(x.reshape(b * 3, n, 3)).reshape(b, 3, -1)
    xa, xb, xc = x[:, 0], x[:, 1], x[:, 2]
    ca, cb, cc_ = codes[:, 0], codes[:, 1], codes[:, 2]
    y_ab = net(xa, ca, cb)
    y_abc = net(y_ab, cb, cc_)
    y_abca = net(y_abc, cc_, ca)
    y_aba = net(y_ab, cb, ca)
    cd = (chamfer(y_ab, xb)[0] + chamfer(y_abc, xc)[0] + chamfer(y_abca, xa)[0]).mean()
    cycle = ((y_abca - xa).pow(2).sum(-1).mean() + (y_aba - xa).pow(2).sum(-1).mean())
    return {"total": cd + alpha_cycle * cycle, "chamfer": cd, "cycle": cycle}


class CCTrainer:
    """Optimises a DeformationNet on one sequence of normalised frames (N_k, 3)."""

    def __init__(self, frames: list[np.ndarray], config: SolverConfig, device: torch.device):
        if len(frames) < 2:
            raise ValueError("cc needs at least 2 frames")
        self.config, self.device = config, device
        self.frames = [torch.as_tensor(f, dtype=torch.float32, device=device) for f in frames]
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        self.net = DeformationNet(config.code_size, config.encoder_widths,
                                  config.decoder_widths).to(device)
        self.optimiser = torch.optim.Adam(self.net.parameters(), lr=config.learning_rate)
        self.iteration = 0
        self.history: list[dict[str, float]] = []
        self._codes: torch.Tensor | None = None

    def learning_rate(self, iteration: int) -> float:
        drops = sum(iteration >= f * self.config.iterations for f in self.config.lr_drops)
        return self.config.learning_rate * 0.1**drops

    def _draw(self, frame: int) -> torch.Tensor:
        cloud = self.frames[frame]
        idx = self.rng.integers(0, len(cloud), size=self.config.points_per_frame)
        return cloud[torch.as_tensor(idx, device=self.device)]

    def step(self) -> dict[str, float]:
        """One Adam step on config.pairs_per_step random triplets."""
        for group in self.optimiser.param_groups:
            group["lr"] = self.learning_rate(self.iteration)
        triplets = random_triplets(len(self.frames), self.config.pairs_per_step, self.rng)
        x = torch.stack([torch.stack([self._draw(int(f)) for f in t]) for t in triplets])
        losses = cc_losses(self.net, x, self.config.alpha_cycle)
        self.optimiser.zero_grad(set_to_none=True)
        losses["total"].backward()
        self.optimiser.step()
        self.iteration += 1
        self._codes = None
        return {k: float(v.detach()) for k, v in losses.items()}

    def run(self, on_log: Callable[[int, dict[str, float]], None] | None = None,
            should_stop: Callable[[], bool] | None = None) -> None:
        """Steps up to config.iterations; Cancelled when should_stop() is True."""
        started = time.monotonic()
        self.net.train()
        while self.iteration < self.config.iterations:
            if should_stop is not None and should_stop():
                raise Cancelled(f"cancelled at iteration {self.iteration}")
            losses = self.step()
            if self.iteration % self.config.log_every == 0 or \
                    self.iteration == self.config.iterations:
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
            n = min(self.config.points_per_frame * 4, min(len(f) for f in self.frames))
            sample = torch.stack([f[torch.as_tensor(rng.choice(len(f), n, replace=False),
                                                    device=self.device)] for f in self.frames])
            self._codes = self.net.encoder(sample)
        return self._codes

    @torch.no_grad()
    def deform(self, a: int, b: int, points: np.ndarray, chunk: int = 20_000) -> np.ndarray:
        """points (Q, 3) of frame a deformed towards frame b: (Q, 3) float64."""
        codes = self.codes()
        out = []
        pts = torch.as_tensor(np.asarray(points, dtype=np.float32), device=self.device)
        for lo in range(0, len(pts), chunk):
            part = pts[lo:lo + chunk].unsqueeze(0)
            out.append(self.net(part, codes[a:a + 1], codes[b:b + 1])[0])
        return torch.cat(out).double().cpu().numpy()

    def match(self, a: int, b: int, points_a: np.ndarray) -> np.ndarray:
        """Where points_a (Q, 3) of frame a land in frame b (the protocol's `match`)."""
        if a == b:
            return np.asarray(points_a, dtype=np.float64).copy()
        return self.deform(a, b, points_a)
