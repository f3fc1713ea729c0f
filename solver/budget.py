"""What a run will need, from its configuration and its input's size, before it runs.

The service refuses at submit a job that cannot fit its workers (memory) or
their time limit, instead of letting a worker be killed for memory three times
(service.lifecycle: poison job) or run for a day. Pure Python: the API imports it.

Peak memory is a sum of parts, each a count of float32 values (or weights)
times the number of copies alive at once:

- the runtime (Python, torch, the solver's modules) and a fixed cost a frame;
- the kept input (T frames x n points x 3), with its normalised and aligned
  copies and k-d trees;
- one step's activations: the decoder's on B = 2 x pairs_per_step frames x M
  atlas points (the late phase's, the larger) x its hidden widths, for each
  rigidly moved copy too; the encoder's on B x points_per_frame; the B x M x
  points_per_frame distance matrix of the Chamfer search;
- the weights (with their gradients, Adam's moments, the best attempt kept by
  the recovery, the checkpoint being written) and the frames' codes;
- the output: the surface grids (T x P x R^2 x 3, refined with gradients), the
  scoring samples, and the decoding of up to 31 frames' grids at once.

The copies are fitted to the peak RSS of 13 runs of `tcsr reconstruct` that
vary frames, points, widths, atlas points, rigid copies, grid and scoring sizes
(bench/budget.py prints estimate against measurement; docs/SERVICE.md has the
table): the estimate is 1.0 to 1.3 times the measured peak on all of them.

A step's time is STEP_OVERHEAD_S (the k-d tree queries, the optimiser) plus
its multiply-adds (decoder and encoder for each moved copy, the Jacobian's
extra passes) at STEP_S_PER_GFLOP, both fitted on a 2-core CPU in float32
(bench/budget.py); service settings scale it by the workers' speed.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from solver.config import SolverConfig, decoder_parameters, effective_iterations, has_surface

FLOAT = 4  # bytes
# The process before it reads its input (torch, numpy, ...): 410 MiB covers the
# AVX-512 EPYC (EPYC-BF16), where a TINY run peaked 7 MB above a 390 MiB estimate.
RUNTIME_BYTES = 410 * 1024**2
FRAME_BYTES = 3 * 1024**2 // 2  # measured a frame, not one array's (fitted, as below)
INPUT_COPIES = 10.0  # the kept clouds, normalised and aligned, their k-d trees
DECODER_COPIES = 1.5  # fitted (bench/budget.py), like every count of copies here
ENCODER_COPIES = 1.5
CHAMFER_COPIES = 1.5
WEIGHT_COPIES = 18.0
GRID_COPIES = 20.0  # the grid, its gradient, Adam's moments, refinement temporaries
# The refinement's rigidity rings (12 a vertex) for the frames one backward pass
# holds (solver.refine.ARAP_FRAME_CHUNK): the ring vectors, their rotated rest
# copies, residuals and gradients, as copies of those frames' grids (all 35 of
# walking_cat's at once raised its peak RSS from 685 to 1,084 MB).
RING_COPIES = 170.0
RING_FRAMES = 8
EVAL_COPIES = 1.0
DECODING_COPIES = 0.6  # a decoded chunk's hidden values alive at once (no grad)
STEP_S_PER_GFLOP = 0.024  # seconds a step per 10^9 multiply-adds (2-core CPU, float32)
STEP_OVERHEAD_S = 0.045  # the step's fixed cost: the k-d tree queries, the optimiser


@dataclass(frozen=True)
class Budget:
    """A run's estimated peak memory (bytes), step time and whole time (seconds),
    with the memory by part (bytes) so that a refusal can say what to shrink."""

    peak_bytes: int
    step_s: float
    seconds: float
    parts: dict[str, int]

    def largest_part(self) -> str:
        return max(self.parts, key=self.parts.__getitem__)


def _layer_macs(sizes: list[int]) -> int:
    """Multiply-adds of one point through an MLP of these layer sizes."""
    return sum(a * b for a, b in itertools.pairwise(sizes))


def estimate(config: SolverConfig, n_frames: int, points_per_frame: int) -> Budget:
    """The Budget of `config` on n_frames frames of (at most) points_per_frame points."""
    if n_frames < 1 or points_per_frame < 1:
        raise ValueError(f"need frames and points, got {n_frames} x {points_per_frame}")
    kept = min(points_per_frame, config.input.max_points)
    surface = has_surface(config.method)
    batch = 2 * config.sampling.pairs_per_step
    atlas = max(config.sampling.atlas_points, config.sampling.late_atlas_points or 0)
    losses = config.losses
    copies = losses.rigid_copies if losses.alpha_rigid > 0 and losses.rigid_copies > 1 else 1
    decoder_sizes = [2 + config.model.code_size, *config.model.decoder_widths, 3]
    encoder_sizes = [3, *config.model.encoder_widths, config.model.code_size]
    hidden = sum(config.model.decoder_widths) + 3
    chunk = math.ceil(n_frames / max(1, n_frames // 16))  # frames decoded at once
    parts = {
        "runtime": RUNTIME_BYTES,
        "frames": n_frames * FRAME_BYTES,
        "input": int(n_frames * kept * 3 * FLOAT * INPUT_COPIES),
        "decoder activations": int(batch * copies * atlas * hidden * FLOAT * DECODER_COPIES),
        "encoder activations": int(batch * copies * config.sampling.points_per_frame
                                   * sum(encoder_sizes) * FLOAT * ENCODER_COPIES),
        "chamfer matrix": int(batch * atlas * config.sampling.points_per_frame * FLOAT
                              * CHAMFER_COPIES),
        "weights": int((decoder_parameters(config) + n_frames * config.model.code_size)
                       * FLOAT * WEIGHT_COPIES),
    }
    if surface:
        vertices = config.model.n_patches * config.outputs.mesh_resolution**2
        parts["surface grids"] = int(n_frames * vertices * 3 * FLOAT * GRID_COPIES)
        if config.refine.steps and config.refine.alpha_arap > 0:
            parts["refinement rings"] = int(min(n_frames, RING_FRAMES) * vertices * 3 * FLOAT
                                            * RING_COPIES)
        parts["scoring samples"] = int(n_frames * config.outputs.eval_points * 3 * FLOAT
                                       * EVAL_COPIES)
        parts["decoding"] = int(chunk * max(vertices, config.outputs.eval_points)
                                * hidden * FLOAT * DECODING_COPIES)
    macs = batch * copies * (atlas * _layer_macs(decoder_sizes)
                             + config.sampling.points_per_frame * _layer_macs(encoder_sizes))
    macs += batch * config.sampling.metric_points * _layer_macs(decoder_sizes) * 2  # the Jacobian
    step_s = STEP_OVERHEAD_S + STEP_S_PER_GFLOP * macs / 1e9
    steps = effective_iterations(config, n_frames)  # one attempt: a run not mended
    steps += config.refine.steps if surface else 0
    return Budget(peak_bytes=int(sum(parts.values())), step_s=step_s,
                  seconds=step_s * steps, parts=parts)
