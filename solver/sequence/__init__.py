"""Sequence input: every supported format -> a validated list of float32 (N_k, 3) arrays.

numpy/scipy/trimesh/plyfile/pypcd4/laspy only (no torch): the API process uses
it to validate uploads.
"""

from solver.sequence.validate import SequenceError, SequenceLimits, validate_frame, validate_frames

__all__ = ["SequenceError", "SequenceLimits", "validate_frame", "validate_frames"]
