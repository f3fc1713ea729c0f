"""Solver configuration: methods, presets and every tunable, in pure Python.

No torch and no numpy here, so the HTTP service can validate parameters and
show defaults without loading the solver. `parameter_schema()` is the single
list of tunables that the API and the CLI expose.

Methods:
- ``our``: Chamfer + metric consistency + L_rigid, progressive sampling
  (Bednarik et al., TPAMI / ICCV 2021).
- ``atlasnet``: Chamfer only (Groueix et al., CVPR 2018), same machinery.
- ``dsr``: Chamfer + the differential-surface-representation distortion terms
  (Bednarik et al., CVPR 2020).
- ``nricp``, ``cc``: baselines without an atlas (solver.baselines): non-rigid
  ICP (Amberg et al., 2007) and cycle-consistent deformation (Groueix et al., 2019).

Presets:
- ``paper``: the published settings (for GPUs).
- ``fast``: the sizes and schedule that reach the paper's accuracy fastest on a
  CPU; each choice is documented next to its field in `_FAST`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from typing import Any

METHODS = ("our", "atlasnet", "dsr", "nricp", "cc")
SURFACE_METHODS = ("our", "atlasnet", "dsr")  # the atlas methods; nricp and cc track points
PRESETS = ("fast", "paper")
PAIR_SAMPLING = ("adjacent", "random")
PRECISIONS = ("auto", "float32", "bfloat16")
DEVICES = ("auto", "cpu", "cuda")
NRICP_STRATEGIES = ("direct", "propagate-nn", "propagate-hungarian", "propagate-deform")


@dataclass
class SolverConfig:
    """Every setting of one reconstruction run. Lengths are in normalised units
    (the first frame's largest bounding-box side is 1)."""

    method: str = "our"
    preset: str = "fast"
    seed: int = 0
    device: str = "auto"
    # Model.
    n_patches: int = 10
    code_size: int = 256
    encoder_widths: tuple[int, ...] = (64, 128, 256)
    # fast: 3 hidden layers hold the fit; 2 lose 1.1-1.6 AUC on walking_cat, 4 of 128
    # gain ~0.2 for 1.5x the products (docs/SOLVER.md, twenty-first round)
    decoder_widths: tuple[int, ...] = (128, 128, 128)
    frame_offsets: bool = True  # a learned code offset per frame on top of PointNet's
    frame_offset_lr_scale: float = 1.0  # their learning rate relative to the rest
    align_frames: bool = True  # rigid pre-alignment to the middle frame (solver.align)
    place_patches: bool = True  # start from flat squares spread over the middle frame
    geodesic_patches: bool = False  # each square fits the points nearest along the surface
    dense_nearest: bool = True  # atlas->input Chamfer term against the whole cloud (k-d tree)
    skip_dead_encoder: bool = False  # once PointNet's head is dead on every frame, skip it
    code_gain: float = 1.0  # scale of the code's initial weights (0: one atlas for all)
    output_gain: float = 0.1  # scale of the patch MLPs' initial last layer
    uv_gain: float = 1.0  # scale of the UV weights' initial bound (>1: curved patches)
    # Optimisation.
    iterations: int = 6000
    iterations_per_frame: int = 0  # a floor: a run takes max(iterations, this x frames) steps
    learning_rate: float = 1e-3
    precision: str = "float32"  # bfloat16: the networks' matrix products (losses in float32)
    lr_drops: tuple[float, ...] = (0.8, 0.9)  # fractions of iterations; lr /= 10 at each
    pairs_per_step: int = 2
    points_per_frame: int = 1000  # input points drawn per frame per step
    atlas_points: int = 1000  # UV points sampled per frame per step (over all patches)
    metric_points: int = 0  # of those, the ones whose Jacobian enters the metric terms (0: all)
    late_atlas_points: int = 0  # atlas_points from late_from on (0: atlas_points throughout)
    late_from: float = 0.9  # fraction of iterations where late_atlas_points take over
    # Losses.
    alpha_mc: float = 0.1
    alpha_rigid: float = 0.1
    alpha_dsr: float = 0.001
    alpha_jump: float = 0.0  # weight of the hinge on jumps between a pair's atlases (0: off)
    jump_factor: float = 3.0  # a jump is a move beyond this x the clouds' own motion
    rigid_copies: int = 4  # including the identity
    rigid_max_translation: float = 0.2
    delta: int = 1
    pair_sampling: str = "adjacent"
    progressive: bool = True
    progressive_start: float = 0.15  # fraction of iterations where the window starts to widen
    progressive_end: float = 0.75  # fraction where it covers the whole sequence
    progressive_initial_frames: int = 5
    progressive_frame_steps: int = 0  # >0: a frame joins every this many steps (end follows)
    target_area: float | None = None  # DSR total-area term, when known
    # Refinement (solver.refine): the atlas's grids as meshes with one shared metric.
    refine_iterations: int = 0  # 0: off
    refine_alpha_metric: float = 1e-3
    refine_alpha_smooth: float = 1e-3
    # Recovery (solver.quality): restarts with another seed when the report says poor.
    recovery_attempts: int = 0
    quality_strain_check: float = 0.10  # a frame's seam strain from which it is weak
    quality_strain_poor: float = 0.13  # ... broken (the run's verdict: poor)
    # Baselines (solver.baselines): nricp and cc.
    reference_frame: int = -1  # frame whose points are tracked through the sequence; -1: middle
    nricp_strategy: str = "direct"
    nricp_source_points: int = 2000  # points of the source frame deformed by nrICP
    nricp_neighbours: int = 8  # k of the source's k-nearest-neighbour graph
    alpha_cycle: float = 1.0  # cc: weight of the cycle-consistency loss
    cc_window: int = 0  # cc: triplets within this many frames, far pairs chained (0: any)
    # Input and output.
    max_input_points: int = 10000  # points kept per frame (subsampled above)
    eval_points: int = 3125  # scoring sample, EVALUATION.md
    mesh_resolution: int = 24  # R of the surface grid per patch (GLB, queries)
    collapse_ratio: float = 1e-3  # EVALUATION.md collapsed-patch filter
    checkpoint_every_s: float = 120.0
    log_every: int = 25
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (tuples become lists)."""
        out = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SolverConfig:
        """Inverse of `to_dict`; unknown keys raise ValueError."""
        data = dict(data)
        method = data.pop("method", "our")
        preset = data.pop("preset", "fast")
        data.pop("notes", None)
        return make_config(method, preset, **data)


# The `fast` preset: tuned on walking_cat on a 2-core CPU with bench/accuracy.py;
# docs/SOLVER.md has the measurements behind each choice. Besides the
# dataclass defaults above (place_patches, align_frames, frame_offsets):
_FAST: dict[str, Any] = {
    # Many frames a step, few points each: the shared decoder then drifts less
    # between the frames it sees (AUC 81 -> 90 at 2,000 steps, cheaper steps).
    "pairs_per_step": 8,
    "points_per_frame": 250,
    "atlas_points": 250,
    # The global rotation is taken out by the rigid pre-alignment, so L_rigid's
    # rotated copies (3-4x the cost of a step) are off; the paper preset keeps them.
    "alpha_rigid": 0.0,
    # The score still rises with steps (walking_cat AUC 90.4 / 93.0 / 94.3 at
    # 2k / 6k / 9k; seeds 0-2 with the squares fitted along the surface 96.08,
    # 96.44, 93.82 at 9k -> 96.73, 96.93, 95.66 at 12k; seed 2 gives 87.17 with
    # the seventeenth round's code). 12,000 take 9-13
    # minutes on 2 cores of the machines measured (558 and 677 s with bfloat16
    # below, 771 s in float32), about 23 on a 2.0 GHz Xeon without bfloat16
    # instructions (by its step cost); 16,000 would gain 0.3 more. Those times
    # are before the late phase below (x1.10) and the dead-encoder skip; with
    # both, 826 s on 2 threads of a 2-core AMD EPYC without bfloat16 and 528 s
    # on a Xeon with it; with the Chamfer's cheaper backward and 1,000 late
    # atlas points, 576 s on that Xeon (nineteenth round); with the cheaper
    # nearest-point search too, 955 s on that AMD EPYC (twentieth round); with
    # 750 late atlas points and Jacobians on one UV point a patch, 519 and 623 s
    # (the same run twice) in float32 on 2 threads of a third-generation Zen
    # EPYC (twenty-second round); with pykdtree's lookups, 327 s in bfloat16
    # on 2 threads of a 2-core Xeon (404 s with cKDTree; twenty-fourth round).
    "iterations": 12000,
    # The PointNet head is dead on every frame from about step 1,000 (its code
    # is then a constant): skipping it makes the later steps 0.73-0.85 as costly,
    # for the same scores (walking_cat seeds 0-2 97.20, 97.32, 88.48 -> 97.22,
    # 97.27, 88.48; seed 2 breaks either way, seventeenth round).
    "skip_dead_encoder": True,
    # The learning rate falls late (paper: at 80% and 90%): the whole sequence
    # then trains together at the full rate for longer (walking_cat AUC 94.31 and
    # 94.34 -> 94.54 and 95.28 for seeds 0 and 1, rotated 94.60 -> 95.03,
    # ama_crane 90.25 and 76.99 -> 92.39 and 79.48).
    "lr_drops": (0.9, 0.95),
    # Long sequences need steps per frame, not per run (ama_crane, 175 frames:
    # AUC 67.3 at 6k steps, 77.9 at 15k).
    "iterations_per_frame": 170,
    # Four times the atlas points for the last quarter of the run: the
    # input-to-atlas term's samples lie closer, the atlas covers more of the
    # surface (67% -> 74-80% of its area) and every pair of frames agrees
    # better. 500 late points: walking_cat seeds 0, 1 96.73, 96.93 -> 97.20,
    # 97.32 in float32 (sixteenth round), ama_crane seed 0 94.32 -> 94.61;
    # 1,000: +0.13 to +0.17 more on each of six runs against the same run with
    # 500 (eighteenth and nineteenth rounds), for 9-15% more time on a
    # bfloat16 CPU, which the Chamfer's cheaper backward pays for; in float32
    # a late step costs 1.7 times one with 500 (twentieth round). Dense
    # samples all along gain as much but cost 45% more; 1,000 from 60% of the
    # run gain 0.14-0.42 over 500, for a fifth to a third more time (over 10
    # minutes on 2 cores). 750 score as 1,000 on walking_cat seed 0 (97.41 in
    # float32) and make the late quarter 0.74 of its time (twenty-second round).
    "late_atlas_points": 750,
    "late_from": 0.75,
    # Jacobians (two extra passes through each patch MLP) on one UV point per
    # patch of its 25 (75 late), drawn anew each step: the metric terms are met
    # as well. walking_cat seeds 0-3 with 10 a patch: 97.29, 97.41, 91.67 (a
    # break), 96.97 (bfloat16); with one: 97.41, 97.31, 95.74, 97.03, rotated
    # 96.89 (bfloat16) -> 97.23. A float32 step is 0.76-0.91 of one with 10
    # (twenty-first and twenty-second rounds).
    "metric_points": 10,
    # Curved patches: the UV weights start at 11x the concatenated layer's bound
    # (about a layer's default for (u, v) alone), so the patches wrap the legs
    # instead of cutting through them (walking_cat CD 0.80 -> 0.55).
    "uv_gain": 11.0,
    # Metric consistency x 10 holds the curved patches' neighbouring frames together.
    "alpha_mc": 1.0,
    # The window starts widening at 5% and gains a frame every 105 steps: on
    # walking_cat it covers the sequence at 31%, on ama_crane (175 frames) at 65%.
    "progressive_start": 0.05,
    "progressive_frame_steps": 105,
    # A hinge on jumps: the same (patch, u, v) may move between a pair's frames
    # up to 3x the clouds' own motion for free (seed breaks: walking_cat seed 1
    # 91.08 -> 95.72, ama_crane seed 0 86.19 -> 88.46).
    "alpha_jump": 10.0,
    # Each starting square fits the points nearest its centre along the surface:
    # in space, a square at a foot took in the next foot too, and the cat's
    # seeds broke where legs cross (walking_cat seeds 0-3: 95.71, 95.72, 86.94,
    # 89.93 -> 96.08, 96.44, 93.82, 96.26).
    "geodesic_patches": True,
    # The second stage (solver.refine, docs/refinement.md): the atlas's grids
    # refined as explicit meshes against the clouds with one rest metric shared
    # by all frames; walking_cat seeds 0 and 1 gain about +0.3 AUC and -1.8 sL2
    # for about a minute on one thread.
    "refine_iterations": 300,
    # A run whose quality report (solver.quality, docs/quality.md) says poor is
    # trained again from another seed, at most twice, and the best by the
    # report is kept: a run that does not break costs only the report.
    "recovery_attempts": 2,
    # The networks' matrix products in bfloat16 where the CPU has bfloat16
    # instructions (AMX, AVX512-BF16), float32 elsewhere and on GPUs: a step is
    # 18% cheaper, the accuracy the same (walking_cat seeds 0-2 96.73, 96.93,
    # 95.66 -> 97.07, 96.59, 95.76; rotated 96.88 -> 96.53; ama_crane 94.32 ->
    # 95.37; docs/SOLVER.md, twelfth round).
    "precision": "auto",
}

# The published settings (Bednarik et al., TPAMI; the supplementary's table).
_PAPER: dict[str, Any] = {
    "n_patches": 10,
    "code_size": 1024,
    "encoder_widths": (64, 128, 1024),
    "decoder_widths": (1026, 513, 256),
    "iterations": 200_000,
    "learning_rate": 1e-3,
    "lr_drops": (0.8, 0.9),
    "pairs_per_step": 2,
    "points_per_frame": 2500,
    "atlas_points": 2500,
    "rigid_copies": 12,
    "delta": 1,
    "place_patches": False,
    "align_frames": False,
    "frame_offsets": False,
    "dense_nearest": False,
    "iterations_per_frame": 0,
    "metric_points": 0,
    "code_gain": 1.0,
    "output_gain": 1.0,
}

_METHOD_DEFAULTS: dict[str, dict[str, Any]] = {
    "our": {},
    # The baselines as published: no metric consistency, no rigidity, no jump
    # hinge, no progressive sampling and no pre-alignment, PyTorch's default
    # start for the patches (the same network otherwise).
    "atlasnet": {"alpha_mc": 0.0, "alpha_rigid": 0.0, "alpha_jump": 0.0, "progressive": False,
                 "rigid_copies": 1, "align_frames": False, "uv_gain": 1.0,
                 "geodesic_patches": False},
    "dsr": {"alpha_mc": 0.0, "alpha_rigid": 0.0, "alpha_jump": 0.0, "progressive": False,
            "rigid_copies": 1, "align_frames": False, "uv_gain": 1.0,
            "geodesic_patches": False},
    "nricp": {"alpha_mc": 0.0, "alpha_rigid": 0.0, "alpha_jump": 0.0, "progressive": False,
              "rigid_copies": 1, "iterations_per_frame": 0},
    "cc": {"alpha_mc": 0.0, "alpha_rigid": 0.0, "alpha_jump": 0.0, "progressive": False,
           "rigid_copies": 1,
           "code_size": 256, "decoder_widths": (256, 256, 128), "learning_rate": 1e-3,
           "iterations": 3000, "pairs_per_step": 4, "iterations_per_frame": 0},
}

# The baselines as published: no refinement stage (it stays available to the
# atlas baselines as an override).
for _baseline in ("atlasnet", "dsr", "nricp", "cc"):
    _METHOD_DEFAULTS[_baseline]["refine_iterations"] = 0
    _METHOD_DEFAULTS[_baseline]["recovery_attempts"] = 0

_FIELDS = {f.name: f for f in dataclasses.fields(SolverConfig)}
_NOT_TUNABLE = {"method", "preset", "notes"}

_HELP: dict[str, str] = {
    "seed": "random seed; runs are reproducible for a seed",
    "device": "cpu, cuda or auto",
    "n_patches": "number of atlas patches P",
    "code_size": "latent code size of each frame",
    "encoder_widths": "PointNet per-point MLP widths (last = code size before the head)",
    "decoder_widths": "hidden widths of each patch's MLP",
    "frame_offsets": "learn a code offset per frame on top of the PointNet code",
    "frame_offset_lr_scale": "learning rate of the per-frame code offsets, relative",
    "align_frames": "rigidly pre-align every frame to the middle frame's pose (ICP chain)",
    "place_patches": "start from flat squares spread over the middle frame (data-dependent)",
    "geodesic_patches": "fit each starting square to the points nearest its centre along the "
                        "surface (a k-nearest graph), not in space",
    "dense_nearest": "Chamfer's atlas-to-input term looks up the whole cloud, not the drawn sample",
    "skip_dead_encoder": "once the PointNet head's hidden ReLU is zero on every frame, skip the "
                         "encoder (the same codes while it is dead, steps about a quarter "
                         "cheaper; a slightly different trajectory)",
    "code_gain": "scale of the code's initial decoder weights (0: every frame starts alike)",
    "output_gain": "scale of the patch MLPs' initial last layer",
    "uv_gain": "scale of the UV weights' initial bound: above 1 the patches start curved and "
               "fit the surface closer; with the preset's window they then slide "
               "(docs/SOLVER.md, seventh round)",
    "iterations": "optimisation steps",
    "iterations_per_frame": "a floor for long sequences: at least this many steps per frame "
                            "(0: off)",
    "learning_rate": "Adam learning rate",
    "precision": "float32, bfloat16 for the networks' matrix products (losses stay float32), "
                 "or auto: bfloat16 on CPUs with bfloat16 instructions (AMX, AVX512-BF16)",
    "lr_drops": "fractions of the iterations where the learning rate is divided by 10",
    "pairs_per_step": "frame pairs per optimisation step",
    "points_per_frame": "input points drawn per frame per step",
    "atlas_points": "UV points sampled per frame per step, over all patches",
    "late_atlas_points": "atlas points per frame from late_from on (0: atlas_points throughout)",
    "late_from": "fraction of iterations where late_atlas_points take over",
    "metric_points": "of the atlas points, how many carry Jacobians for the metric terms (0: all)",
    "alpha_mc": "weight of the metric-consistency loss",
    "alpha_rigid": "weight of L_rigid",
    "alpha_dsr": "weight of the DSR distortion terms (method dsr)",
    "alpha_jump": "weight of the jump hinge: the same (patch, u, v) of a pair's two frames "
                  "moving further apart than jump_factor x the clouds' motion (0: off)",
    "jump_factor": "the jump hinge's allowance, in units of the 95th percentile of the "
                   "nearest-point distances between the two frames' clouds",
    "rigid_copies": "rigidly moved copies per frame for L_rigid, the identity included",
    "rigid_max_translation": "largest translation of a rigid copy",
    "delta": "largest frame distance |i - j| of a metric-consistency pair",
    "pair_sampling": "adjacent (within delta) or random frame pairs",
    "progressive": "progressive sampling: start from the middle frames and widen",
    "progressive_start": "fraction of the iterations where the window starts widening",
    "progressive_end": "fraction of the iterations where the window covers the sequence",
    "progressive_initial_frames": "frames in the initial window",
    "progressive_frame_steps": "0: the window widens from progressive_start to progressive_end; "
                               "above 0: it gains one frame every this many steps from "
                               "progressive_start, and progressive_end is only a cap",
    "target_area": "known total surface area for the DSR area term (normalised units)",
    "refine_iterations": "steps of the second stage that refines the atlas's surface grids as "
                         "meshes with one metric shared by all frames (atlas methods; 0: off)",
    "refine_alpha_metric": "refinement: weight of the shared rest metric (robust)",
    "refine_alpha_smooth": "refinement: weight of the smoothness of each frame's correction",
    "recovery_attempts": "atlas methods: how many times a run that its quality report calls "
                         "poor is trained again from another seed (the best by the report is "
                         "kept; 0: never)",
    "quality_strain_check": "quality report: a frame's seam strain (99th percentile, in units "
                            "of the first frame's largest side) from which it is weak",
    "quality_strain_poor": "quality report: a frame's seam strain from which it is broken and "
                           "the run poor (recovery_attempts then trains again)",
    "reference_frame": "nricp, cc: frame whose points are tracked in the outputs (-1: middle)",
    "nricp_strategy": "nricp: direct pairs, or propagate-nn / -hungarian / -deform frame to frame",
    "nricp_source_points": "nricp: points of the source frame that are deformed",
    "nricp_neighbours": "nricp: k of the source's nearest-neighbour graph (stiffness edges)",
    "alpha_cycle": "cc: weight of the cycle-consistency loss over triplets",
    "cc_window": "cc: draw triplets within this many frames and deform far pairs through the "
                 "frames between, this many a step (0: any triplet, one step)",
    "max_input_points": "points kept per frame; larger frames are subsampled",
    "eval_points": "points of the scoring sample per frame",
    "mesh_resolution": "grid resolution R per patch of the output surface",
    "collapse_ratio": "a patch whose mean det(g) is below this share of the mean is collapsed",
    "checkpoint_every_s": "seconds between checkpoints",
    "log_every": "iterations between progress reports",
}


MAX_LIST_LENGTH = 8  # layers of a width list, entries of lr_drops
MAX_DECODER_PARAMETERS = 64_000_000  # the atlas decoder's weights, all patches
MAX_GRID_VERTICES = 262_144  # n_patches x mesh_resolution^2: one frame's surface grid
MAX_LOG_ROWS = 20_000  # iterations / log_every: loss rows a job keeps and answers


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"{value} is not a finite number")
    return value


def decoder_parameters(config: SolverConfig) -> int:
    """Weights of the atlas decoder, all patches: (2 + code) -> widths -> 3 each."""
    sizes = [2 + config.code_size, *config.decoder_widths, 3]
    return config.n_patches * sum((a + 1) * b for a, b in itertools.pairwise(sizes))


def _coerce(name: str, value: Any) -> Any:
    """Convert value to the type of field `name`; ValueError naming the key."""
    default = _FIELDS[name].default
    try:
        if name == "target_area":
            return None if value is None else _finite(float(value))
        if isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            if isinstance(value, bool | int):
                return bool(value)
            raise ValueError(value)
        if isinstance(default, int):
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(value)
            return int(value)
        if isinstance(default, float):
            if isinstance(value, bool):
                raise ValueError(value)
            return _finite(float(value))
        if isinstance(default, str):
            return str(value)
        if isinstance(default, tuple):
            if isinstance(value, str):
                value = [v for v in value.replace(",", " ").split() if v]
            kind = type(default[0]) if default else float
            if len(value) > MAX_LIST_LENGTH:
                raise ValueError(f"more than {MAX_LIST_LENGTH} entries")
            items = tuple(kind(v) for v in value)
            return tuple(_finite(v) for v in items) if kind is float else items
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"parameter {name!r}: cannot use {value!r} ({exc})") from exc
    return value


def _check(config: SolverConfig) -> None:
    """Range checks; ValueError naming the parameter."""

    def need(ok: bool, name: str, what: str) -> None:
        if not ok:
            raise ValueError(f"parameter {name!r} must be {what}, got {getattr(config, name)!r}")

    need(config.method in METHODS, "method", f"one of {METHODS}")
    need(config.preset in PRESETS, "preset", f"one of {PRESETS}")
    need(config.device in DEVICES, "device", f"one of {DEVICES}")
    need(config.pair_sampling in PAIR_SAMPLING, "pair_sampling", f"one of {PAIR_SAMPLING}")
    need(config.precision in PRECISIONS, "precision", f"one of {PRECISIONS}")
    need(1 <= config.n_patches <= 64, "n_patches", "between 1 and 64")
    need(1 <= config.code_size <= 4096, "code_size", "between 1 and 4096")
    need(len(config.encoder_widths) >= 1, "encoder_widths", "a non-empty list")
    need(len(config.decoder_widths) >= 1, "decoder_widths", "a non-empty list")
    for name in ("encoder_widths", "decoder_widths"):
        need(all(1 <= w <= 4096 for w in getattr(config, name)), name, "widths in 1..4096")
    weights = decoder_parameters(config)
    need(weights <= MAX_DECODER_PARAMETERS, "decoder_widths",
         f"small enough for at most {MAX_DECODER_PARAMETERS:,} decoder weights over all "
         f"patches (these give {weights:,})")
    need(0 < config.frame_offset_lr_scale <= 1e3, "frame_offset_lr_scale", "in (0, 1000]")
    need(0 <= config.code_gain <= 1e3, "code_gain", "in [0, 1000]")
    need(0 <= config.output_gain <= 1e3, "output_gain", "in [0, 1000]")
    need(0 < config.uv_gain <= 1e3, "uv_gain", "in (0, 1000]")
    need(1 <= config.iterations <= 10_000_000, "iterations", "between 1 and 10,000,000")
    need(0 <= config.iterations_per_frame <= 100_000, "iterations_per_frame",
         "between 0 and 100,000")
    need(0 < config.learning_rate < 1, "learning_rate", "in (0, 1)")
    need(all(0 < f < 1 for f in config.lr_drops), "lr_drops", "fractions in (0, 1)")
    need(1 <= config.pairs_per_step <= 64, "pairs_per_step", "between 1 and 64")
    need(10 <= config.points_per_frame <= 100_000, "points_per_frame", "between 10 and 100,000")
    need(config.atlas_points >= config.n_patches, "atlas_points", "at least n_patches")
    need(config.atlas_points <= 100_000, "atlas_points", "at most 100,000")
    metric_ok = config.n_patches <= config.metric_points <= config.atlas_points
    need(config.metric_points == 0 or metric_ok, "metric_points",
         "0 (all) or between n_patches and atlas_points")
    need(config.late_atlas_points == 0
         or max(config.n_patches, config.metric_points) <= config.late_atlas_points <= 100_000,
         "late_atlas_points", "0 (off) or between n_patches (and metric_points) and 100,000")
    need(0 <= config.late_from <= 1, "late_from", "a fraction in [0, 1]")
    need(0 < config.jump_factor <= 1e3, "jump_factor", "in (0, 1000]")
    for name in ("alpha_mc", "alpha_rigid", "alpha_dsr", "alpha_jump", "alpha_cycle"):
        need(0 <= getattr(config, name) <= 1e6, name, "in [0, 1,000,000]")
    need(1 <= config.rigid_copies <= 64, "rigid_copies", "between 1 and 64")
    need(0 <= config.rigid_max_translation <= 10, "rigid_max_translation", "in [0, 10]")
    need(1 <= config.delta <= 1000, "delta", "between 1 and 1000")
    need(
        0 <= config.progressive_start <= config.progressive_end <= 1,
        "progressive_start",
        "<= progressive_end, both in [0, 1]",
    )
    need(2 <= config.progressive_initial_frames <= 100_000, "progressive_initial_frames",
         "between 2 and 100,000")
    need(0 <= config.progressive_frame_steps <= 1_000_000, "progressive_frame_steps",
         "between 0 and 1,000,000")
    need(config.target_area is None or 0 < config.target_area <= 1e6, "target_area",
         "in (0, 1,000,000]")
    need(0 <= config.refine_iterations <= 100_000, "refine_iterations", "between 0 and 100,000")
    for name in ("refine_alpha_metric", "refine_alpha_smooth"):
        need(math.isfinite(getattr(config, name)) and 0 <= getattr(config, name) <= 1e3, name,
             "a finite number in [0, 1000]")
    need(0 <= config.recovery_attempts <= 5, "recovery_attempts", "between 0 and 5")
    need(math.isfinite(config.quality_strain_check) and 0 <= config.quality_strain_check <= 10,
         "quality_strain_check", "a finite number in [0, 10]")
    need(math.isfinite(config.quality_strain_poor)
         and config.quality_strain_check <= config.quality_strain_poor <= 10,
         "quality_strain_poor", "a finite number in [quality_strain_check, 10]")
    need(-1 <= config.reference_frame <= 100_000, "reference_frame",
         "between -1 (the middle frame) and 100,000")
    need(config.nricp_strategy in NRICP_STRATEGIES, "nricp_strategy", f"one of {NRICP_STRATEGIES}")
    need(10 <= config.nricp_source_points <= 100_000, "nricp_source_points", "in 10..100,000")
    need(3 <= config.nricp_neighbours <= 64, "nricp_neighbours", "between 3 and 64")
    need(0 <= config.cc_window <= 100_000, "cc_window", "between 0 (any triplet) and 100,000")
    need(100 <= config.max_input_points <= 1_000_000, "max_input_points",
         "between 100 and 1,000,000")
    need(config.n_patches <= config.eval_points <= 100_000, "eval_points",
         "between n_patches and 100,000")
    need(2 <= config.mesh_resolution <= 256, "mesh_resolution", "between 2 and 256")
    need(config.n_patches * config.mesh_resolution**2 <= MAX_GRID_VERTICES, "mesh_resolution",
         f"at most {math.isqrt(MAX_GRID_VERTICES // config.n_patches)} with "
         f"{config.n_patches} patches (n_patches x mesh_resolution^2 <= {MAX_GRID_VERTICES:,})")
    need(0 <= config.collapse_ratio < 1, "collapse_ratio", "in [0, 1)")
    need(0 < config.checkpoint_every_s <= 86_400, "checkpoint_every_s", "in (0, 86,400] s")
    fewest = -(-config.iterations // MAX_LOG_ROWS)
    need(1 <= config.log_every <= 1_000_000 and config.iterations // config.log_every
         <= MAX_LOG_ROWS, "log_every",
         f"between {fewest} (iterations / {MAX_LOG_ROWS:,}: at most {MAX_LOG_ROWS:,} loss rows) "
         f"and 1,000,000")


def make_config(method: str = "our", preset: str = "fast", **overrides: Any) -> SolverConfig:
    """The configuration of `method` under `preset`, with overrides applied.

    Precedence: dataclass defaults < preset < method defaults < overrides.
    Raises ValueError for an unknown method, preset or parameter, or a bad value.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    values: dict[str, Any] = {}
    values.update(_PAPER if preset == "paper" else _FAST)
    values.update(_METHOD_DEFAULTS[method])
    for name, value in overrides.items():
        if name not in _FIELDS or name in _NOT_TUNABLE:
            raise ValueError(f"unknown parameter {name!r}")
        if value is not None or name == "target_area":
            values[name] = value
    if overrides.get("iterations") is not None and overrides.get("iterations_per_frame") is None:
        values["iterations_per_frame"] = 0  # an explicit step count is taken as it is
    coerced = {name: _coerce(name, value) for name, value in values.items()}
    config = SolverConfig(method=method, preset=preset, **coerced)
    if preset == "paper" and "code_size" not in overrides:
        config.encoder_widths = (*config.encoder_widths[:-1], config.code_size)
    _check(config)
    return config


def has_surface(method: str) -> bool:
    """Whether a method's outputs include a surface (an atlas: surface.npz, GLBs,
    (patch, u, v) maps); nricp and cc track input points instead."""
    return method in SURFACE_METHODS


def effective_iterations(config: SolverConfig, n_frames: int) -> int:
    """The steps a run on n_frames frames takes: max(iterations,
    iterations_per_frame x n_frames), capped at 10,000,000."""
    return min(max(config.iterations, config.iterations_per_frame * n_frames), 10_000_000)


def total_steps(config: SolverConfig, n_frames: int) -> int:
    """All the steps a run on n_frames frames reports (`Progress.total`): the
    training's `effective_iterations`, then the refinement's for atlas methods."""
    refine = config.refine_iterations if has_surface(config.method) else 0
    return effective_iterations(config, n_frames) + refine


def effective_window_end(config: SolverConfig, n_frames: int) -> float:
    """Where (fraction of the steps) the progressive window covers n_frames
    frames: progressive_end, or with progressive_frame_steps k > 0,
    progressive_start + (n_frames - initial frames) x k / steps, capped at
    progressive_end. Rounded to 6 decimals, so that applying it twice changes
    nothing and a run with the resolved end set explicitly is the same run."""
    if not config.progressive or config.progressive_frame_steps == 0:
        return config.progressive_end
    missing = max(n_frames - config.progressive_initial_frames, 0)
    steps = effective_iterations(config, n_frames)
    end = config.progressive_start + missing * config.progressive_frame_steps / steps
    return min(config.progressive_end, round(end, 6))


def parameter_schema() -> dict[str, dict[str, Any]]:
    """Every tunable: name -> {type, default (fast preset, method our), help}."""
    defaults = make_config()
    schema: dict[str, dict[str, Any]] = {}
    for name, fld in _FIELDS.items():
        if name in _NOT_TUNABLE:
            continue
        default = getattr(defaults, name)
        if name == "target_area":
            kind = "float"
        elif isinstance(default, tuple):
            kind = "list[int]" if default and isinstance(default[0], int) else "list[float]"
        else:
            kind = type(fld.default).__name__
        schema[name] = {
            "type": kind,
            "default": list(default) if isinstance(default, tuple) else default,
            "help": _HELP.get(name, ""),
        }
    return schema
