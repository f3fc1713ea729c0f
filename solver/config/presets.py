"""Presets as data: path -> (value, the reason in one line).

`fast` reaches the paper's accuracy fastest on a 2-core CPU; `paper` is the
published setting (for GPUs). docs/presets.md gives each choice's measured
effect; docs/results.md the runs behind them.
"""

from __future__ import annotations

from typing import Any

Choice = tuple[Any, str]

FAST: dict[str, Choice] = {
    "sampling.pairs_per_step": (8, "many frames a step, few points each: the shared decoder "
                                "drifts less between the frames it sees"),
    "sampling.points_per_frame": (250, "see pairs_per_step: cheap steps over many frames"),
    "sampling.atlas_points": (250, "see pairs_per_step"),
    "losses.alpha_rigid": (0.0, "the rigid pre-alignment takes out the global rotation, so "
                           "L_rigid's copies (3-4x a step's cost) are off"),
    "schedule.iterations": (12_000, "the score still rises with steps; 12,000 take 5-16 minutes "
                            "on 2 cores (docs/results.md)"),
    "schedule.skip_dead_encoder": (True, "PointNet's head is dead on every frame from about "
                                   "step 1,000: skipping it makes later steps cheaper, same "
                                   "scores"),
    "schedule.lr_drops": ((0.9, 0.95), "the whole sequence trains together at the full rate "
                          "for longer"),
    "schedule.iterations_per_frame": (170, "long sequences need steps per frame, not per run"),
    "sampling.late_atlas_points": (750, "denser atlas samples for the last quarter: the atlas "
                                   "covers more of the surface and frames agree better"),
    "sampling.late_from": (0.75, "see late_atlas_points"),
    "sampling.metric_points": (10, "Jacobians on one UV point per patch (of 25) meet the metric "
                               "terms as well, for a cheaper step"),
    "model.uv_gain": (11.0, "curved patches: they wrap the legs instead of cutting through them"),
    "losses.alpha_mc": (1.0, "holds the curved patches' neighbouring frames together"),
    "progressive.start": (0.05, "the window starts widening early ..."),
    "progressive.frame_steps": (105, "... and gains a frame every 105 steps"),
    "losses.alpha_jump": (10.0, "a hinge on jumps of a material point between a pair's frames "
                          "mends seed breaks"),
    "start.geodesic_patches": (True, "starting squares fit the points nearest along the "
                               "surface, so a square at a foot does not take in the next foot"),
    "refine.steps": (300, "the second stage gains accuracy for about a minute "
                     "(docs/method.md, refinement)"),
    "quality.recovery_attempts": (2, "a run its report calls poor is trained again from "
                                  "another seed, at most twice; the best by the report is kept"),
    "schedule.precision": ("auto", "bfloat16 where the CPU has bfloat16 instructions: a step "
                           "18% cheaper, the accuracy the same"),
}

PAPER: dict[str, Choice] = {
    "model.code_size": (1024, "the published sizes (Bednarik et al., supplementary)"),
    "model.encoder_widths": ((64, 128, 1024), "published"),
    "model.decoder_widths": ((1026, 513, 256), "published"),
    "model.frame_offsets": (False, "not in the paper"),
    "model.output_gain": (1.0, "PyTorch's default start"),
    "schedule.iterations": (200_000, "published"),
    "schedule.lr_drops": ((0.8, 0.9), "published"),
    "sampling.pairs_per_step": (2, "published"),
    "sampling.points_per_frame": (2500, "published"),
    "sampling.atlas_points": (2500, "published"),
    "sampling.dense_nearest": (False, "Chamfer against the drawn sample, as published"),
    "losses.rigid_copies": (12, "published"),
    "start.place_patches": (False, "not in the paper"),
    "start.align_frames": (False, "not in the paper"),
}

PRESETS: dict[str, dict[str, Choice]] = {"fast": FAST, "paper": PAPER}
