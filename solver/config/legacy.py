"""Reading configurations stored before the sectioned layout (job rows, reports).

Until tcsr 0.1 every setting was a flat name; this maps each one to its path.
Settings that were removed (never changed by a preset, a method or a measured
result) are dropped: their values were the constants the code now uses.
"""

from __future__ import annotations

from typing import Any

FLAT_TO_PATH: dict[str, str] = {
    "seed": "seed", "device": "device",
    "n_patches": "model.n_patches", "code_size": "model.code_size",
    "encoder_widths": "model.encoder_widths", "decoder_widths": "model.decoder_widths",
    "frame_offsets": "model.frame_offsets", "output_gain": "model.output_gain",
    "uv_gain": "model.uv_gain",
    "align_frames": "start.align_frames", "place_patches": "start.place_patches",
    "geodesic_patches": "start.geodesic_patches",
    "iterations": "schedule.iterations", "iterations_per_frame": "schedule.iterations_per_frame",
    "learning_rate": "schedule.learning_rate", "lr_drops": "schedule.lr_drops",
    "precision": "schedule.precision", "skip_dead_encoder": "schedule.skip_dead_encoder",
    "pairs_per_step": "sampling.pairs_per_step", "points_per_frame": "sampling.points_per_frame",
    "atlas_points": "sampling.atlas_points", "metric_points": "sampling.metric_points",
    "late_atlas_points": "sampling.late_atlas_points", "late_from": "sampling.late_from",
    "dense_nearest": "sampling.dense_nearest",
    "progressive": "progressive.enabled", "progressive_start": "progressive.start",
    "progressive_end": "progressive.end",
    "progressive_initial_frames": "progressive.initial_frames",
    "progressive_frame_steps": "progressive.frame_steps",
    "alpha_mc": "losses.alpha_mc", "alpha_rigid": "losses.alpha_rigid",
    "alpha_dsr": "losses.alpha_dsr", "alpha_jump": "losses.alpha_jump",
    "rigid_copies": "losses.rigid_copies", "delta": "losses.delta",
    "refine_iterations": "refine.steps", "refine_alpha_metric": "refine.alpha_metric",
    "refine_alpha_smooth": "refine.alpha_smooth",
    "recovery_attempts": "quality.recovery_attempts",
    "quality_strain_check": "quality.strain_check", "quality_strain_poor": "quality.strain_poor",
    "reference_frame": "tracking.reference_frame",
    "nricp_strategy": "nricp.strategy", "nricp_source_points": "nricp.source_points",
    "nricp_neighbours": "nricp.neighbours",
    "alpha_cycle": "cc.alpha_cycle", "cc_window": "cc.window",
    "max_input_points": "input.max_points",
    "eval_points": "outputs.eval_points", "mesh_resolution": "outputs.mesh_resolution",
    "checkpoint_every_s": "outputs.checkpoint_every_s", "log_every": "outputs.log_every",
}
REMOVED = frozenset({"frame_offset_lr_scale", "code_gain", "pair_sampling",
                     "rigid_max_translation", "jump_factor", "collapse_ratio", "target_area",
                     "notes"})


def is_flat(data: dict[str, Any]) -> bool:
    """Whether a stored configuration has the flat layout."""
    if any(isinstance(v, dict) for v in data.values()):
        return False  # sections
    return any("." in FLAT_TO_PATH.get(k, "") or k in REMOVED for k in data)


def nest(data: dict[str, Any]) -> dict[str, Any]:
    """A flat stored configuration as path -> value (method and preset kept)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in REMOVED:
            continue
        out[FLAT_TO_PATH.get(key, key)] = value
    return out
