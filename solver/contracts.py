"""The names the solver's outputs go by and the formats it reads: the one list
that the CLI, the worker, the API's routes, its /info and (through /info) the
web read. Pure Python, so that every layer may import it."""

from __future__ import annotations

import re
from dataclasses import dataclass

FRAME_FORMATS: dict[str, str] = {
    ".ply": "ply",
    ".obj": "obj",
    ".xyz": "xyz",
    ".txt": "xyz",
    ".csv": "xyz",
    ".npy": "npy",
    ".pcd": "pcd",
    ".las": "las",
    ".laz": "laz",
}
"""File extension of one frame -> frame format name."""

SEQUENCE_FORMATS: dict[str, str] = {".zip": "zip", ".npz": "npz", ".npy": "npy"}
"""File extension of a whole sequence in one file -> its format name."""


@dataclass(frozen=True)
class Asset:
    """One downloadable result of a job."""

    description: str
    surface: bool  # only methods with a surface (the atlas methods) write it


ANIMATION_GLB = "animation.glb"
FRAME_GLB = "frames/{k}.glb"
ASSETS: dict[str, Asset] = {
    ANIMATION_GLB: Asset("Animated surface (GLB: morph targets and an animation clip)", True),
    FRAME_GLB: Asset("One frame's surface (GLB)", True),
    "reconstruction.npz": Asset("Reconstruction samples (NPZ)", False),
    "input.npz": Asset("Input point clouds as used (NPZ)", False),
    "correspondences.npz": Asset("Correspondence maps (NPZ)", False),
    "surface.npz": Asset("Surface grids (NPZ)", True),
    "quality.npz": Asset("Quality report per vertex and frame (NPZ)", True),
    "report.json": Asset("Run report: settings, losses, timings, quality (JSON)", False),
}
"""Asset name (FRAME_GLB with k the frame index, from 0) -> what it is."""

COPIED_FILES = tuple(n for n in ASSETS if not n.endswith(".glb"))
"""The solver's own files that become assets as they are (the GLBs are exported)."""

_FRAME_GLB_RE = r"frames/(\d{1,5})\.glb"


def asset_pattern(*, surface_only: bool = False) -> re.Pattern[str]:
    """A pattern that matches every asset name (or only the surface methods')."""
    names = [re.escape(n) if n != FRAME_GLB else _FRAME_GLB_RE
             for n, a in ASSETS.items() if a.surface or not surface_only]
    return re.compile("^(" + "|".join(names) + ")$")


def frame_glb_name(k: int) -> str:
    """The asset name of frame k's GLB."""
    return FRAME_GLB.format(k=k)


def frame_of_glb(name: str) -> int | None:
    """k for the asset name of frame k's GLB, None for any other name."""
    match = re.fullmatch(_FRAME_GLB_RE, name)
    return int(match.group(1)) if match else None
