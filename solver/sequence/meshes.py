"""Area-uniform point sampling of triangle meshes and mesh sequences (numpy only)."""

from __future__ import annotations

import numpy as np

from solver.sequence.validate import SequenceError


def check_mesh(vertices: np.ndarray, faces: np.ndarray, where: str = "mesh") -> None:
    """Raise SequenceError unless vertices (V, 3) / faces (F, 3) form a usable triangle mesh."""
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise SequenceError(f"{where}: vertices must have shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise SequenceError(f"{where}: faces must have shape (F, 3) (triangles), got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise SequenceError(f"{where}: faces must be integer vertex indices, got {faces.dtype}")
    if len(faces) == 0:
        raise SequenceError(f"{where}: the mesh has no faces")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise SequenceError(
            f"{where}: face indices out of range 0..{len(vertices) - 1} "
            f"(found {int(faces.min())}..{int(faces.max())})"
        )


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas (F,) of the triangles faces (F, 3) over vertices (V, 3), float64."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    n_points: int,
    rng: np.random.Generator,
    where: str = "mesh",
) -> np.ndarray:
    """n_points area-uniform random points (n_points, 3) float32 on the mesh surface."""
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    check_mesh(vertices, faces, where)
    areas = face_areas(vertices, faces)
    total = float(areas.sum())
    if not np.isfinite(total) or total <= 0.0:
        raise SequenceError(f"{where}: the mesh has zero (or non-finite) surface area")
    idx = rng.choice(len(faces), size=n_points, p=areas / total)
    r1 = np.sqrt(rng.random(n_points))
    r2 = rng.random(n_points)
    w0, w1, w2 = 1.0 - r1, r1 * (1.0 - r2), r1 * r2
    v = np.asarray(vertices, dtype=np.float64)
    tri = faces[idx]
    pts = w0[:, None] * v[tri[:, 0]] + w1[:, None] * v[tri[:, 1]] + w2[:, None] * v[tri[:, 2]]
    return pts.astype(np.float32)


def sample_mesh_sequence(
    vertices: np.ndarray, faces: np.ndarray, n_points: int, seed: int = 0
) -> list[np.ndarray]:
    """Independent area-uniform samples of every frame of a mesh sequence.

    vertices (T, V, 3), faces (F, 3) shared by all frames; returns T arrays of
    shape (n_points, 3) float32. Each frame gets its own random faces and
    barycentric coordinates (no correspondence leaks through the sampling).
    """
    vertices = np.asarray(vertices)
    if vertices.ndim != 3 or vertices.shape[2] != 3:
        raise SequenceError(f"mesh sequence: vertices must be (T, V, 3), got {vertices.shape}")
    if n_points < 1:
        raise SequenceError(f"mesh sequence: n_points must be positive, got {n_points}")
    rng = np.random.default_rng(seed)
    return [
        sample_surface(v, faces, n_points, rng, where=f"mesh sequence: frame {k}")
        for k, v in enumerate(vertices)
    ]
