"""The optimisation loop of the atlas methods (our, atlasnet, dsr).

The sequence is normalised (first frame's centroid to the origin, its largest
bounding-box side to 1) before training; `solver.reconstruction` undoes it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from solver.config import SolverConfig
from solver.config.sections import ModelSection
from solver.files import atomic_write
from solver.losses import chamfer, metric_tensor
from solver.model import AtlasModel, initial_patches
from solver.nearest import FrameNeighbours
from solver.schedule import FrameSampler
from solver.terms import StepBatch, build_terms

# The dead-encoder check (`Trainer._check_encoder`): every this many steps, on up
# to this many points of each frame, this many dead checks in a row.
DEAD_CHECK_EVERY = 100
DEAD_CHECK_POINTS = 1000
DEAD_CHECKS = 3


class Cancelled(Exception):
    """The run was stopped by its should_stop callback (a checkpoint was written)."""


@dataclass
class TrainingState:
    """What a checkpoint holds besides the model and optimiser."""

    iteration: int = 0
    elapsed_s: float = 0.0
    history: list[dict] = field(default_factory=list)
    encoder_dead_checks: int = 0  # checks in a row that found the PointNet head dead
    encoder_constant_from: int | None = None  # the step from which it is skipped


def resolve_device(name: str) -> torch.device:
    """'auto' -> cuda when available, else cpu."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but torch sees no CUDA device")
    return torch.device(name)


def resolve_precision(name: str, device: torch.device) -> str:
    """'auto' -> 'bfloat16' on a CPU with bfloat16 matrix instructions (AMX or
    AVX512-BF16: there the networks' products are ~20% faster), else 'float32'.
    GPUs get float32 under 'auto' (not measured there)."""
    if name != "auto":
        return name
    if device.type != "cpu":
        return "float32"
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")  # torch.cpu, private
    fast = any(getattr(torch.cpu, probe, lambda: False)() for probe in probes)
    return "bfloat16" if fast else "float32"


def normalise_frames(
    frames: list[np.ndarray],
) -> tuple[list[np.ndarray], np.ndarray, float]:
    """Frames (N_k, 3) -> normalised float32 frames, centre (3,), scale."""
    first = np.asarray(frames[0], dtype=np.float64)
    centre = first.mean(axis=0)
    scale = float((first.max(axis=0) - first.min(axis=0)).max())
    out = [((np.asarray(f, np.float64) - centre) / scale).astype(np.float32) for f in frames]
    return out, centre, scale


def build_model(model: ModelSection, n_frames: int) -> AtlasModel:
    """The atlas network of the configuration's `model` section for n_frames frames."""
    return AtlasModel(model.n_patches, model.code_size, model.encoder_widths,
                      model.decoder_widths, n_frames=n_frames if model.frame_offsets else 0)


class Trainer:
    """Optimises one atlas model on one normalised sequence.

    Args:
        frames: T normalised float32 arrays (N_k, 3).
        config: the run's configuration.
        device: where to compute.
    """

    def __init__(self, frames: list[np.ndarray], config: SolverConfig, device: torch.device):
        self.config = config
        self.device = device
        self.precision = resolve_precision(config.schedule.precision, device)
        torch.manual_seed(config.seed)
        self.model = build_model(config.model, len(frames))
        self.model.decoder.reset_parameters(output_gain=config.model.output_gain,
                                            uv_gain=config.model.uv_gain)
        if config.start.place_patches:
            middle = frames[len(frames) // 2]
            centres, axes = initial_patches(middle, config.model.n_patches, config.seed,
                                            geodesic=config.start.geodesic_patches)
            self.model.decoder.place_patches(torch.from_numpy(centres), torch.from_numpy(axes))
        self.model = self.model.to(device)
        offsets = [self.model.frame_offsets]
        others = [p for name, p in self.model.named_parameters() if name != "frame_offsets"]
        self.optimiser = torch.optim.Adam(
            [{"params": others}, {"params": offsets}],
            lr=config.schedule.learning_rate,
            # One kernel per operation over all the tensors (the default on GPUs):
            # on the CPU too the same numbers as the per-tensor loop, and cheaper.
            foreach=True,
        )
        self.seen = np.zeros(len(frames), dtype=bool)  # frames whose offset is in use
        self.frames = [torch.from_numpy(f).to(device) for f in frames]
        self.neighbours = FrameNeighbours(self.frames) if config.sampling.dense_nearest else None
        self.terms = build_terms(config, frames)  # besides Chamfer (solver.terms)
        self.sampler = FrameSampler(
            len(frames),
            delta=config.losses.delta,
            progressive=config.progressive.enabled,
            initial=config.progressive.initial_frames,
            start=config.progressive.start,
            end=config.progressive.end,
        )
        self.rng = np.random.default_rng(config.seed)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.state = TrainingState()

    # -- one step -----------------------------------------------------------
    def low_precision(self) -> torch.autocast:
        """The encoder's and decoder's matrix products in bfloat16 when
        config.schedule.precision says so (the losses stay in float32); else a no-op.
        Training only: `Reconstruction` samples and projects in float32."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16,
                              enabled=self.precision == "bfloat16")

    def learning_rate(self, iteration: int) -> float:
        schedule = self.config.schedule
        drops = sum(iteration >= f * schedule.iterations for f in schedule.lr_drops)
        return schedule.learning_rate * 0.1**drops

    def draw_points(self, frame_ids: np.ndarray) -> torch.Tensor:
        """(B, N, 3) random input points of the given frames (with replacement
        only where a frame has fewer than points_per_frame)."""
        n = self.config.sampling.points_per_frame
        out = []
        for k in frame_ids:
            cloud = self.frames[int(k)]
            if cloud.shape[0] >= n:
                idx = torch.randperm(cloud.shape[0], generator=self.generator)[:n]
            else:
                idx = torch.randint(cloud.shape[0], (n,), generator=self.generator)
            out.append(cloud[idx.to(self.device)])
        return torch.stack(out)

    def step(self) -> dict[str, float]:
        """One optimisation step; returns its losses (total, chamfer and the terms
        in use: metric, rigid, dsr), scalars in normalised units."""
        cfg = self.config
        if (cfg.schedule.skip_dead_encoder and self.state.encoder_constant_from is None
                and self.state.iteration % DEAD_CHECK_EVERY == 0 and self.state.iteration):
            self._check_encoder()
        progress = self.state.iteration / max(cfg.schedule.iterations, 1)
        pairs = self.sampler.pairs(progress, cfg.sampling.pairs_per_step, self.rng)
        frame_ids = pairs.reshape(-1)  # i0, j0, i1, j1, ...
        self._warm_start_offsets(frame_ids)
        points = self.draw_points(frame_ids)  # (B, N, 3)
        batch = points.shape[0]
        sampling = cfg.sampling
        late = sampling.late_atlas_points and progress >= sampling.late_from
        n_atlas = sampling.late_atlas_points if late else sampling.atlas_points
        per_patch = max(n_atlas // cfg.model.n_patches, 1)
        uv = torch.rand(cfg.model.n_patches, per_patch, 2, generator=self.generator).to(self.device)

        need_metric = any(term.needs_metric for term in self.terms)
        ids = torch.as_tensor(frame_ids, device=self.device)
        # The Jacobian costs two more passes per point: metric_points carries it on
        # the first UV points of each patch only.
        metric_per_patch = (max(sampling.metric_points // cfg.model.n_patches, 1)
                            if sampling.metric_points else None)
        with self.low_precision():
            codes = self.model.codes(points, ids)
            surface, jac = self.model.decoder(uv, codes, jacobian=need_metric,
                                              jacobian_points=metric_per_patch)
        atlas = surface.reshape(batch, -1, 3)
        dense = None
        if self.neighbours is not None:
            dense = self.neighbours.nearest(atlas, frame_ids)
        cd_per_frame, nearest = chamfer(atlas, points, dense)
        total = cd_per_frame.mean()
        losses = {"chamfer": total}
        step = StepBatch(pairs, ids, points, uv, atlas,
                         metric_tensor(jac) if need_metric else None, nearest, dense)
        for term in self.terms:
            value = term(step, self)
            total = total + term.weight * value
            losses[term.name] = value

        for group in self.optimiser.param_groups:
            group["lr"] = self.learning_rate(self.state.iteration)
        self.optimiser.zero_grad(set_to_none=True)
        total.backward()
        self.optimiser.step()
        self.state.iteration += 1
        return {"total": float(total.detach()), **{k: float(v.detach()) for k, v in losses.items()}}

    def _check_encoder(self) -> None:
        """Skip the encoder from now on once its head has been dead on every frame
        (`PointNetEncoder.is_dead`, on up to DEAD_CHECK_POINTS points of each,
        evenly strided) DEAD_CHECKS checks in a row. The codes stay what they
        were, the encoder's last bias still trains, and nothing before it gets a
        gradient while the head is dead; the step no longer pays for the
        per-point MLP. The check samples the clouds, so a step's own draw can
        still wake the head for a few steps where the encoder is computed: that
        is the skip's small difference in the numbers."""
        clouds = [f[:: max(1, len(f) // DEAD_CHECK_POINTS)] for f in self.frames]
        with self.low_precision():
            dead = self.model.encoder.is_dead(clouds)
        self.state.encoder_dead_checks = self.state.encoder_dead_checks + 1 if dead else 0
        if self.state.encoder_dead_checks >= DEAD_CHECKS:
            self.model.encoder.constant = True
            self.state.encoder_constant_from = self.state.iteration

    @torch.no_grad()
    def _warm_start_offsets(self, frame_ids: np.ndarray) -> None:
        """A frame entering the window starts from its nearest seen frame's code
        offset (progressive sampling then grows the atlas frame by frame)."""
        if not self.model.frame_offsets.shape[0]:
            return
        for k in np.unique(frame_ids):
            if self.seen[k]:
                continue
            seen = np.flatnonzero(self.seen)
            if seen.size:
                nearest = seen[np.argmin(np.abs(seen - k))]
                self.model.frame_offsets[k] = self.model.frame_offsets[nearest]
            self.seen[k] = True

    # -- loop -------------------------------------------------------------------
    def run(
        self,
        on_log: Callable[[int, dict[str, float], float], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        checkpoint_path: Path | None = None,
    ) -> TrainingState:
        """Optimise until config.schedule.iterations; logs every config.outputs.log_every steps.

        on_log(iteration, mean losses since the last log, elapsed seconds).
        """
        cfg = self.config
        last_checkpoint = time.monotonic()
        started = time.monotonic() - self.state.elapsed_s
        sums: dict[str, float] = {}
        count = 0
        while self.state.iteration < cfg.schedule.iterations:
            if should_stop is not None and should_stop():
                self.state.elapsed_s = time.monotonic() - started
                if checkpoint_path is not None:
                    self.save(checkpoint_path)
                raise Cancelled(f"stopped at iteration {self.state.iteration}")
            losses = self.step()
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + v
            count += 1
            it = self.state.iteration
            if it % cfg.outputs.log_every == 0 or it == cfg.schedule.iterations:
                self.state.elapsed_s = time.monotonic() - started
                mean = {k: v / count for k, v in sums.items()}
                self.state.history.append(
                    {"iteration": it, "elapsed_s": round(self.state.elapsed_s, 3), **mean}
                )
                sums, count = {}, 0
                if on_log is not None:
                    on_log(it, mean, self.state.elapsed_s)
            if (
                checkpoint_path is not None
                and time.monotonic() - last_checkpoint >= cfg.outputs.checkpoint_every_s
            ):
                self.state.elapsed_s = time.monotonic() - started
                self.save(checkpoint_path)
                last_checkpoint = time.monotonic()
        self.state.elapsed_s = time.monotonic() - started
        return self.state

    # -- checkpoints ------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Write a resumable checkpoint atomically (temporary file, then rename)."""
        payload = {
            "config": self.config.to_dict(),
            "model": self.model.state_dict(),
            "optimiser": self.optimiser.state_dict(),
            "sampler": self.sampler.state_dict(),
            "seen": self.seen.copy(),
            "rng": self.rng.bit_generator.state,
            "generator": self.generator.get_state(),
            "state": self.state.__dict__,
        }
        atomic_write(Path(path), lambda tmp: torch.save(payload, tmp))

    def load(self, path: Path) -> None:
        """Restore a checkpoint written by `save` for the same sequence and model."""
        payload = torch.load(path, map_location=self.device, weights_only=False)
        saved = SolverConfig.from_dict(payload["config"])
        for key in ("model.n_patches", "model.code_size", "model.encoder_widths",
                    "model.decoder_widths", "method"):
            if saved.get(key) != self.config.get(key):
                raise ValueError(f"checkpoint {path} was made with {key}={saved.get(key)!r}, "
                                 f"not {self.config.get(key)!r}")
        if len(payload["sampler"]["counts"]) != len(self.frames):
            raise ValueError(f"checkpoint {path} was made for another sequence")
        self.model.load_state_dict(payload["model"])
        self.optimiser.load_state_dict(payload["optimiser"])
        self.sampler.load_state_dict(payload["sampler"])
        self.seen = np.asarray(payload["seen"], dtype=bool).copy()
        self.rng.bit_generator.state = payload["rng"]
        self.generator.set_state(payload["generator"])
        self.state = TrainingState(**payload["state"])
        self.model.encoder.constant = self.state.encoder_constant_from is not None
