"""Sequence input: every supported format -> a validated list of float32 (N_k, 3) arrays.

numpy/scipy/trimesh/plyfile/pypcd4/laspy only (no torch): the API process uses
it to validate uploads.

- `load_sequence(path)`: a folder or zip of per-frame files (PLY, OBJ, XYZ/TXT,
  NPY, PCD, LAS/LAZ; natural order of names), an NPZ (`points` (T, N, 3),
  per-frame arrays, or a mesh sequence `vertices` (T, V, 3) + `faces` with
  ground truth), or an NPY (T, N, 3).
- `load_sequence_from_files([(name, bytes | path), ...])`: the same for uploads.
- `validate_frames(frames)`: the checks alone, on arrays already in memory.
- `sample_mesh_sequence(vertices, faces, n, seed)`: independent area-uniform
  samples per frame.
"""

from solver.sequence.formats import FRAME_FORMATS, read_frame, write_frame
from solver.sequence.load import (
    LoadedSequence,
    LoadOptions,
    load_sequence,
    load_sequence_from_files,
    natural_key,
    natural_sorted,
)
from solver.sequence.meshes import sample_mesh_sequence, sample_surface
from solver.sequence.validate import SequenceError, SequenceLimits, validate_frame, validate_frames

__all__ = [
    "FRAME_FORMATS",
    "LoadOptions",
    "LoadedSequence",
    "SequenceError",
    "SequenceLimits",
    "load_sequence",
    "load_sequence_from_files",
    "natural_key",
    "natural_sorted",
    "read_frame",
    "sample_mesh_sequence",
    "sample_surface",
    "validate_frame",
    "validate_frames",
    "write_frame",
]
