"""bench/refine_probe.py's slide-free start: every grid vertex moved onto the
true surface at its mean material point, the same in every frame."""

import numpy as np

from bench.refine_probe import slide_free
from bench.slide_probe import carry


def bent_sheet(n_frames: int = 4, n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A triangulated unit square bent more in each frame: vertices (T, n^2, 3), faces."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            faces += [(a, a + n, a + 1), (a + 1, a + n, a + n + 1)]
    frames = []
    for t in range(n_frames):
        bend = 0.4 * t
        frames.append(np.stack([np.sin(bend * u) / bend if bend else u, v,
                                (1 - np.cos(bend * u)) / bend if bend else 0 * u], -1))
    return np.stack(frames).reshape(n_frames, -1, 3), np.array(faces)


def test_slide_free_holds_every_vertex_at_one_material_point():
    gt, faces = bent_sheet()
    rng = np.random.default_rng(0)
    material = rng.uniform(0.2, 0.8, (3 * 3, 2))  # (u, v) of 9 vertices of one 3 x 3 patch
    flat0 = np.c_[material, np.zeros(len(material))]
    first = np.broadcast_to(gt[0], gt.shape)
    vertices = carry(np.repeat(flat0[None], len(gt), 0), first, gt, faces)
    slid = vertices.copy()
    moved = (flat0 + np.array([0.1, 0.05, 0.0]))[None]  # frame 2's material slid by (0.1, 0.05)
    slid[2] = carry(moved, first[:1], gt[2:3], faces)[0]
    grid = np.stack([slid.reshape(len(gt), 3, 3, 3), vertices.reshape(len(gt), 3, 3, 3)],
                    1).astype(np.float32)
    patch_ok = np.array([True, False])

    out = slide_free(grid, patch_ok, gt, faces)

    back = carry(out[:, 0].reshape(len(gt), 9, 3).astype(np.float64), gt, first, faces)
    np.testing.assert_allclose(back, np.broadcast_to(back[0], back.shape), atol=1e-5)
    np.testing.assert_allclose(back[0, :, :2], material + np.array([0.1, 0.05]) / 4, atol=1e-5)
    np.testing.assert_array_equal(out[:, 1], grid[:, 1])  # a collapsed patch stays
