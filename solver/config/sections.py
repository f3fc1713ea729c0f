"""The sections of a run's configuration: one pydantic model per component.

Each field carries its type, bounds and a one-line description; `public=True`
marks the curated set a user should touch (the CLI's own flags, the web form's
first fields). Lengths are in normalised units (the first frame's largest
bounding-box side is 1). No torch and no numpy here, so the HTTP service can
validate parameters without loading the solver.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

MAX_LIST_LENGTH = 8  # layers of a width list, entries of lr_drops
NRICP_STRATEGIES = ("direct", "propagate-nn", "propagate-hungarian", "propagate-deform")


def _no_bool(value: Any) -> Any:
    """An integer or float field refuses True/False (pydantic would take them as 1/0)."""
    if isinstance(value, bool):
        raise ValueError("a number is needed, not a boolean")
    return value


def _words(value: Any) -> Any:
    """A list may be given as text: "64, 128 256"."""
    if isinstance(value, str):
        return [v for v in value.replace(",", " ").split() if v]
    return value


Int = Annotated[int, BeforeValidator(_no_bool)]
Float = Annotated[float, BeforeValidator(_no_bool)]
Widths = Annotated[tuple[Annotated[int, Field(ge=1, le=4096)], ...],
                   BeforeValidator(_words), Field(min_length=1, max_length=MAX_LIST_LENGTH)]
Fractions = Annotated[tuple[Annotated[float, Field(gt=0, lt=1)], ...],
                      BeforeValidator(_words), Field(max_length=MAX_LIST_LENGTH)]


def knob(default: Any, description: str, *, public: bool = False, **bounds: Any) -> Any:
    """A field with its one-line description; public marks the curated set."""
    extra = {"public": True} if public else None
    return Field(default, description=description, json_schema_extra=extra, **bounds)


class Section(BaseModel):
    """Unknown keys, NaN and infinities are errors; assignments are validated."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_assignment=True)


class ModelSection(Section):
    """The atlas network (solver.model); cc's deformation network takes its sizes too."""

    n_patches: Int = knob(10, "number of atlas patches P", public=True, ge=1, le=64)
    code_size: Int = knob(256, "latent code size of each frame", ge=1, le=4096)
    encoder_widths: Widths = knob((64, 128, 256), "PointNet per-point MLP widths (the last is "
                                  "the code size before the head)")
    decoder_widths: Widths = knob((128, 128, 128), "hidden widths of each patch's MLP")
    frame_offsets: bool = knob(True, "learn a code offset per frame on top of PointNet's code")
    output_gain: Float = knob(0.1, "scale of the patch MLPs' initial last layer", ge=0, le=1e3)
    uv_gain: Float = knob(1.0, "scale of the UV weights' initial bound (above 1 the patches "
                          "start curved)", gt=0, le=1e3)


class StartSection(Section):
    """Where the optimisation starts (solver.align, solver.uv)."""

    align_frames: bool = knob(True, "rigidly pre-align every frame to the middle frame's pose "
                              "(an ICP chain)")
    place_patches: bool = knob(True, "start from flat squares spread over the middle frame")
    geodesic_patches: bool = knob(False, "fit each starting square to the points nearest its "
                                  "centre along the surface (a k-nearest graph), not in space")


class ScheduleSection(Section):
    """Steps, learning rate and arithmetic of the training (solver.optimize)."""

    iterations: Int = knob(6000, "optimisation steps", public=True, ge=1, le=10_000_000)
    iterations_per_frame: Int = knob(0, "a floor for long sequences: at least this many steps "
                                     "per frame (0: off)", ge=0, le=100_000)
    learning_rate: Float = knob(1e-3, "Adam learning rate", gt=0, lt=1)
    lr_drops: Fractions = knob((0.8, 0.9), "fractions of the steps where the learning rate is "
                               "divided by 10")
    precision: Literal["auto", "float32", "bfloat16"] = knob(
        "float32", "float32, bfloat16 for the networks' matrix products (losses stay float32), "
        "or auto: bfloat16 on CPUs with bfloat16 instructions")
    skip_dead_encoder: bool = knob(False, "once the PointNet head's hidden ReLU is zero on every "
                                   "frame, skip the encoder (its codes are then constant)")


class SamplingSection(Section):
    """What one step draws (solver.optimize)."""

    pairs_per_step: Int = knob(2, "frame pairs per optimisation step", ge=1, le=64)
    points_per_frame: Int = knob(1000, "input points drawn per frame per step", ge=10,
                                 le=100_000)
    atlas_points: Int = knob(1000, "UV points sampled per frame per step, over all patches",
                             ge=1, le=100_000)
    metric_points: Int = knob(0, "of the atlas points, how many carry Jacobians for the metric "
                              "terms (0: all)", ge=0, le=100_000)
    late_atlas_points: Int = knob(0, "atlas points per frame from late_from on (0: atlas_points "
                                  "throughout)", ge=0, le=100_000)
    late_from: Float = knob(0.9, "fraction of the steps where late_atlas_points take over",
                            ge=0, le=1)
    dense_nearest: bool = knob(True, "Chamfer's atlas-to-input term looks up the whole cloud, "
                               "not the drawn sample")


class ProgressiveSection(Section):
    """Progressive sampling: the window of frames that pairs are drawn from."""

    enabled: bool = knob(True, "start from the middle frames and widen the window")
    start: Float = knob(0.15, "fraction of the steps where the window starts widening", ge=0,
                        le=1)
    end: Float = knob(0.75, "fraction of the steps where the window covers the sequence (a cap "
                      "with frame_steps)", ge=0, le=1)
    initial_frames: Int = knob(5, "frames in the initial window", ge=2, le=100_000)
    frame_steps: Int = knob(0, "above 0: the window gains one frame every this many steps from "
                            "start", ge=0, le=1_000_000)


class LossesSection(Section):
    """Weights of the training's loss terms (solver.losses); Chamfer's weight is 1."""

    alpha_mc: Float = knob(0.1, "weight of the metric-consistency loss", public=True, ge=0,
                           le=1e6)
    alpha_rigid: Float = knob(0.1, "weight of L_rigid", public=True, ge=0, le=1e6)
    alpha_dsr: Float = knob(0.001, "weight of the DSR distortion terms (method dsr)",
                            public=True, ge=0, le=1e6)
    alpha_jump: Float = knob(0.0, "weight of the hinge on a (patch, u, v) moving between a "
                             "pair's frames beyond 3x the clouds' own motion (0: off)",
                             public=True, ge=0, le=1e6)
    rigid_copies: Int = knob(4, "rigidly moved copies per frame for L_rigid, the identity "
                             "included", ge=1, le=64)
    delta: Int = knob(1, "largest frame distance |i - j| of a metric-consistency pair", ge=1,
                      le=1000)


class RefineSection(Section):
    """The second stage (solver.refine): the grids as meshes with one shared rest shape."""

    steps: Int = knob(0, "steps of the refinement of the atlas's surface grids (atlas methods; "
                      "0: off)", ge=0, le=100_000)
    alpha_arap: Float = knob(1e-3, "weight of the rigidity of every frame's neighbourhoods "
                             "against one shared rest shape (robust)", ge=0, le=1e3)
    arap_radius: Float = knob(0.06, "radius of a vertex's rigidity neighbourhood, normalised "
                              "units (the first frame's largest side is 1)", ge=1e-3, le=1.0)
    alpha_metric: Float = knob(0.0, "weight of the shared rest metric (robust; edge lengths)",
                               ge=0, le=1e3)
    alpha_smooth: Float = knob(0.0, "weight of the smoothness of each frame's correction",
                               ge=0, le=1e3)


class QualitySection(Section):
    """The quality report and recovery (solver.quality)."""

    recovery_attempts: Int = knob(0, "how many times a run that its report calls poor is "
                                  "trained again from another seed (0: never)", ge=0, le=5)
    strain_check: Float = knob(0.10, "a frame's seam strain (99th percentile, normalised units) "
                               "from which it is weak", ge=0, le=10)
    strain_poor: Float = knob(0.13, "a frame's seam strain from which it is broken and the run "
                              "poor", ge=0, le=10)


class TrackingSection(Section):
    """The point-tracking baselines (nricp, cc)."""

    reference_frame: Int = knob(-1, "frame whose points are tracked (-1: the middle)", ge=-1,
                                le=100_000)


class NricpSection(Section):
    """Non-rigid ICP (solver.baselines.nricp)."""

    strategy: Literal[NRICP_STRATEGIES] = knob(  # type: ignore[valid-type]
        "direct", "direct pairs, or propagate frame to frame by nearest neighbours, Hungarian "
        "matching or the deformed points")
    source_points: Int = knob(2000, "points of the source frame that are deformed", ge=10,
                              le=100_000)
    neighbours: Int = knob(8, "k of the source's nearest-neighbour graph (stiffness edges)",
                           ge=3, le=64)


class CcSection(Section):
    """Cycle-consistent deformation (solver.baselines.cc)."""

    alpha_cycle: Float = knob(1.0, "weight of the cycle-consistency loss", public=True, ge=0,
                              le=1e6)
    window: Int = knob(0, "triplets within this many frames, far pairs chained (0: any "
                       "triplet)", ge=0, le=100_000)
    hops: Int = knob(0, "with a window, the first and last frames are at most this many chained "
                     "steps apart: the window widens to (frames - 1) / hops, rounded up, where "
                     "that is wider (0: the window as given)", ge=0, le=100_000)
    fourier_features: Int = knob(64, "random Fourier features of each point the deformation "
                                 "network sees (0: its coordinates only)", ge=0, le=1024)
    fourier_scale: Float = knob(1.5, "standard deviation of their frequencies, cycles per "
                                "normalised unit (frame 0's largest side)", gt=0, le=1000)
    prealign: Literal["none", "rigid", "auto"] = knob(
        "none", "before training, move the frames rigidly into the middle frame's pose "
        "(solver.align; deformed points are moved back): rigid, none, or auto (rigid where "
        "that brings the frames below half their Chamfer distance to the middle frame)")


class InputSection(Section):
    """How the uploaded clouds are used."""

    max_points: Int = knob(10_000, "points kept per frame (larger frames are subsampled)",
                           ge=100, le=1_000_000)


class OutputsSection(Section):
    """What a run writes and how often."""

    mesh_resolution: Int = knob(24, "grid resolution R per patch of the output surface",
                                public=True, ge=2, le=256)
    eval_points: Int = knob(3125, "points of the scoring sample per frame", ge=1, le=100_000)
    checkpoint_every_s: Float = knob(120.0, "seconds between checkpoints", gt=0, le=86_400)
    log_every: Int = knob(25, "steps between progress reports", ge=1, le=1_000_000)
