"""The method registry: each method's defaults, whether it has a surface, and
which pipeline runs it (solver.run holds the pipelines).

Pure Python: the service validates jobs with it and never loads torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

Choice = tuple[Any, str]  # a value and the reason for it in one line

# The published baselines train without the method's extra terms and start.
_NO_TEMPORAL_TERMS: dict[str, Choice] = {
    "losses.alpha_mc": (0.0, "no metric consistency: not part of the baseline"),
    "losses.alpha_rigid": (0.0, "no L_rigid: not part of the baseline"),
    "losses.alpha_jump": (0.0, "no jump hinge: not part of the baseline"),
    "losses.rigid_copies": (1, "no rigid copies"),
    "progressive.enabled": (False, "all frames from the start, as published"),
    "refine.steps": (0, "no second stage, as published (an override turns it on)"),
    "quality.recovery_attempts": (0, "no restarts, as published"),
}
_PLAIN_ATLAS: dict[str, Choice] = {
    **_NO_TEMPORAL_TERMS,
    "start.align_frames": (False, "no pre-alignment, as published"),
    "model.uv_gain": (1.0, "PyTorch's default start for the patches"),
    "start.geodesic_patches": (False, "squares placed in space"),
}
_TRACKING: dict[str, Choice] = {
    **_NO_TEMPORAL_TERMS,
    "schedule.iterations_per_frame": (0, "the step count is the method's own"),
}


@dataclass(frozen=True)
class Method:
    """One reconstruction method.

    surface: its outputs include a surface (surface.npz, GLBs, (patch, u, v)
    maps); the others track input points. pipeline: which of solver.pipelines
    runs it. defaults: path -> (value, reason), over the preset's.
    """

    name: str
    description: str
    surface: bool
    pipeline: Literal["atlas", "tracking"]
    defaults: dict[str, Choice] = field(default_factory=dict)


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("our", "Chamfer + metric consistency + L_rigid, progressive sampling "
           "(Bednarik et al., TPAMI / ICCV 2021)", True, "atlas"),
    Method("atlasnet", "Chamfer only (Groueix et al., CVPR 2018), the same machinery", True,
           "atlas", _PLAIN_ATLAS),
    Method("dsr", "Chamfer + the differential-surface-representation distortion terms "
           "(Bednarik et al., CVPR 2020)", True, "atlas", _PLAIN_ATLAS),
    Method("nricp", "non-rigid ICP (Amberg et al., 2007) tracking the reference frame's points",
           False, "tracking", _TRACKING),
    Method("cc", "cycle-consistent deformation (Groueix et al., 2019) tracking the reference "
           "frame's points", False, "tracking", {
               **_TRACKING,
               "model.code_size": (256, "the deformation network's sizes"),
               "model.decoder_widths": ((256, 256, 128), "the deformation network's sizes"),
               "schedule.learning_rate": (1e-3, "Adam's default"),
               "schedule.iterations": (6000, "about as long as the fast preset's run on a CPU; AUC "
                                         "still rising there (docs/results.md)"),
               "schedule.iterations_per_frame": (170, "the fast preset's steps per frame on "
                                                      "long sequences"),
               "sampling.pairs_per_step": (4, "triplets of frames a step"),
               "cc.window": (3, "triplets of nearby frames, far pairs chained: on walking_cat "
                                "AUC 94.2 at 3,000 steps, against 81.0 for any triplet "
                                "(frequencies of scale 3)"),
               "cc.hops": (20, "wider windows on long sequences: ama_crane 60.6 at 3,000 steps "
                               "with a window of 8 or 16 frames, 55.2 with 3"),
               "cc.prealign": ("auto", "the frames in one pose first where they travel or "
                                       "turn: ama_crane 55.2 at 3,000 steps against 28.6 for "
                                       "no motion; not on kangaroo, where it cost 23 points"),
           }),
)}


def method(name: str) -> Method:
    """The registered method `name`; ValueError listing the others."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}") from None


def has_surface(name: str) -> bool:
    """Whether method `name`'s outputs include a surface."""
    return method(name).surface
