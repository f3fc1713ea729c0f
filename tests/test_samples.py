"""solver.samples and `tcsr sample`: valid sequences whose ground truth is consistent."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cli.main import main
from solver.samples import SAMPLES, make_sample
from solver.sequence import load_sequence, sample_mesh_sequence, validate_frames


def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _edge_lengths(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    return np.linalg.norm(v[faces[:, 0]] - v[faces[:, 1]], axis=-1)


@pytest.mark.parametrize("name", SAMPLES)
def test_sample_is_valid_and_consistent(name):
    s = make_sample(name, n_frames=8, n_points=1500, seed=1)
    assert s.name == name and len(s.frames) == 8
    assert validate_frames(s.frames) and all(f.shape == (1500, 3) for f in s.frames)
    t, v, _ = s.gt_vertices.shape
    assert (t, s.gt_vertices.dtype) == (8, np.float32)
    assert s.faces.min() == 0 and s.faces.max() == v - 1  # every vertex is used
    assert np.isfinite(s.gt_vertices).all()
    # about one unit across
    extent = s.gt_vertices[0].max(0) - s.gt_vertices[0].min(0)
    assert 0.5 < extent.max() < 3.0
    # the points lie on their own frame's surface
    for k in (0, 7):
        dense = sample_mesh_sequence(s.gt_vertices[k: k + 1], s.faces, 50_000, seed=5)[0]
        assert cKDTree(dense).query(s.frames[k])[0].max() < 0.03
    # it deforms: the frames differ beyond a rigid motion (edge lengths or pairwise distances)
    d0 = np.linalg.norm(s.gt_vertices[0][::7, None] - s.gt_vertices[0][None, ::7], axis=-1)
    d4 = np.linalg.norm(s.gt_vertices[4][::7, None] - s.gt_vertices[4][None, ::7], axis=-1)
    assert np.abs(d0 - d4).max() > 0.05
    # per-frame samples are independent (no barycentric coordinates shared across frames)
    near = cKDTree(s.gt_vertices[0]).query(s.frames[0][:50])[1]
    near4 = cKDTree(s.gt_vertices[4]).query(s.frames[4][:50])[1]
    assert (near != near4).mean() > 0.9


def test_sample_is_deterministic_and_seeded():
    a, b = make_sample("sheet", seed=4), make_sample("sheet", seed=4)
    assert all(np.array_equal(x, y) for x, y in zip(a.frames, b.frames, strict=True))
    c = make_sample("sheet", seed=5)
    assert not np.array_equal(a.frames[0], c.frames[0])
    np.testing.assert_array_equal(a.gt_vertices, c.gt_vertices)


def test_walker_is_articulated_and_not_symmetric():
    s = make_sample("walker", n_frames=12)
    v = s.gt_vertices
    # parts move rigidly: edge lengths are kept (skinned capsules on a skeleton)
    np.testing.assert_allclose(_edge_lengths(v[5], s.faces), _edge_lengths(v[0], s.faces),
                               atol=1e-5)
    # ... but the legs move relative to the body
    feet = v[0][:, 1] < 0.15
    assert feet.sum() > 20 and np.abs(v[3][feet, 0] - v[0][feet, 0]).max() > 0.1
    # a front and a back: turning it by 180 degrees about the vertical does not map it onto itself
    c = v[0].mean(0)
    turned = (v[0] - c) @ _rot_y(np.pi).T + c
    assert cKDTree(v[0]).query(turned)[0].mean() > 0.05
    mirrored = (v[0] - c) * np.array([1, 1, -1]) + c  # and left differs from right (one ear)
    assert cKDTree(v[0]).query(mirrored)[0].max() > 0.02


@pytest.mark.parametrize("name", SAMPLES)
def test_rotation_option_turns_up_to_180_degrees(name):
    plain = make_sample(name, n_frames=6, n_points=200)
    turned = make_sample(name, n_frames=6, n_points=200, rotate=True)
    np.testing.assert_allclose(turned.gt_vertices[0], plain.gt_vertices[0], atol=1e-6)
    np.testing.assert_allclose(turned.gt_vertices[-1], plain.gt_vertices[-1] @ _rot_y(np.pi).T,
                               atol=1e-5)
    np.testing.assert_allclose(turned.gt_vertices[3],
                               plain.gt_vertices[3] @ _rot_y(np.pi * 3 / 5).T, atol=1e-5)


def test_noise_option_is_gaussian_with_relative_sigma():
    clean = make_sample("cylinder", n_frames=4, n_points=3000)
    noisy = make_sample("cylinder", n_frames=4, n_points=3000, noise=0.01)
    scale = (clean.gt_vertices[0].max(0) - clean.gt_vertices[0].min(0)).max()
    diff = np.concatenate([n - c for n, c in zip(noisy.frames, clean.frames, strict=True)])
    assert diff.std() == pytest.approx(0.01 * scale, rel=0.05)
    assert abs(diff.mean()) < 0.001 * scale
    np.testing.assert_array_equal(noisy.gt_vertices, clean.gt_vertices)


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown sample 'cat'"):
        make_sample("cat")
    with pytest.raises(ValueError, match="n_frames"):
        make_sample("sheet", n_frames=1)
    with pytest.raises(ValueError, match="noise"):
        make_sample("sheet", noise=-1)


def test_tcsr_sample_writes_every_format(tmp_path, capsys):
    out = tmp_path / "cyl"
    rc = main(["sample", "cylinder", "-o", str(out), "--frames", "5", "--points", "400",
               "--rotate", "--noise", "0.002", "--seed", "2"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "cylinder: 5 frames of 400 points" in printed
    expected = {"ply", "ply_ascii", "obj", "xyz", "npy", "pcd", "las", "mesh_ply", "mesh_obj",
                "ply.zip", "points.npz", "points.npy", "cylinder.npz"}
    assert expected <= {p.name for p in out.iterdir()}
    ref = make_sample("cylinder", n_frames=5, n_points=400, rotate=True, noise=0.002, seed=2)
    for p in out.iterdir():
        seq = load_sequence(p)
        assert len(seq) == 5, p.name
        if p.name.startswith("mesh") or p.name == "cylinder.npz":
            np.testing.assert_allclose(seq.gt_vertices, ref.gt_vertices, atol=1e-6)
        else:
            np.testing.assert_allclose(seq.frames[4], ref.frames[4], atol=2e-6)
    with np.load(out / "cylinder.npz") as d:
        assert set(d.files) == {"vertices", "faces", "frame_names"}
        assert d["faces"].dtype == np.int32 and d["vertices"].dtype == np.float32
        assert list(d["frame_names"]) == [f"frame_{k}.obj" for k in range(1, 6)]
    assert main(["sample", "sheet", "-o", str(tmp_path / "x"), "--frames", "1"]) == 2
    assert "n_frames must be at least 2" in capsys.readouterr().out


def test_every_sample_has_a_description():
    from solver.samples import DESCRIPTIONS

    assert set(DESCRIPTIONS) == set(SAMPLES) and all(DESCRIPTIONS.values())
