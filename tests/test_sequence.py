"""solver.sequence: every format round-trips, names sort naturally, bad input gets clear errors."""

from __future__ import annotations

import contextlib
import io
import random
import zipfile
from pathlib import Path

import numpy as np
import pytest

from solver.samples import make_sample, write_sample
from solver.sequence import (
    LoadOptions,
    SequenceError,
    SequenceLimits,
    load_sequence,
    load_sequence_from_files,
    natural_sorted,
    sample_mesh_sequence,
    validate_frames,
    write_frame,
)

N_FRAMES = 11  # frame_1 .. frame_11: natural order differs from lexicographic order


@pytest.fixture(scope="module")
def sample():
    return make_sample("walker", n_frames=N_FRAMES, n_points=300, seed=3)


@pytest.fixture(scope="module")
def written(sample, tmp_path_factory):
    return write_sample(sample, tmp_path_factory.mktemp("sample"))


def rand_frames(t=3, n=200, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(n, 3)).astype(np.float32) for _ in range(t)]


# ----------------------------------------------------------------------------- round trips

EXACT = ["ply", "ply_ascii", "obj", "xyz", "npy", "pcd", "zip", "npz", "npy_sequence"]


@pytest.mark.parametrize("label", [*EXACT, "las", "laz"])
def test_round_trip_point_formats(label, sample, written):
    if label not in written:
        pytest.skip(f"{label}: no writer backend available")
    seq = load_sequence(written[label])
    assert len(seq) == N_FRAMES
    assert seq.gt_vertices is None
    tol = 0.0 if label in EXACT else 1e-6  # LAS stores integers at 1e-6 resolution
    for got, want in zip(seq.frames, sample.frames, strict=True):
        assert got.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=tol + 1e-12)
    if label not in ("npz", "npy_sequence"):
        stems = [Path(n).stem for n in seq.names]
        assert stems == [f"frame_{k}" for k in range(1, N_FRAMES + 1)]


@pytest.mark.parametrize("label", ["mesh_ply", "mesh_obj", "ground_truth"])
def test_mesh_sequences_keep_ground_truth(label, sample, written):
    seq = load_sequence(written[label], options=LoadOptions(surface_points=500, seed=1))
    assert seq.has_ground_truth
    np.testing.assert_allclose(seq.gt_vertices, sample.gt_vertices, atol=1e-6)
    np.testing.assert_array_equal(seq.gt_faces, sample.faces)
    assert all(f.shape == (500, 3) for f in seq.frames)
    assert any("sampled 500" in n for n in seq.notes)
    # samples lie on the surface of their own frame, not on another frame's
    from scipy.spatial import cKDTree

    dense = sample_mesh_sequence(sample.gt_vertices[[0, 5]], sample.faces, 40_000, seed=9)
    own = cKDTree(dense[1]).query(seq.frames[5])[0]
    other = cKDTree(dense[0]).query(seq.frames[5])[0]
    assert own.max() < 0.03 and other.mean() > 2 * own.mean()
    verts = load_sequence(written[label], options=LoadOptions(mesh_points="vertices"))
    np.testing.assert_allclose(np.stack(verts.frames), sample.gt_vertices, atol=1e-6)


def test_upload_of_per_frame_files_in_shuffled_order(sample, written):
    files = sorted((written["ply"]).iterdir())
    random.Random(0).shuffle(files)
    seq = load_sequence_from_files([(p.name, p.read_bytes()) for p in files])
    assert seq.names == [f"frame_{k}.ply" for k in range(1, N_FRAMES + 1)]
    np.testing.assert_array_equal(seq.frames[9], sample.frames[9])
    # paths work too, and a lone zip / npz upload holds the whole sequence
    assert len(load_sequence_from_files([(p.name, p) for p in files])) == N_FRAMES
    for label in ("zip", "npz", "ground_truth", "npy_sequence"):
        p = written[label]
        assert len(load_sequence_from_files([(p.name, p.read_bytes())])) == N_FRAMES


def test_npz_per_frame_keys_of_different_sizes(tmp_path):
    frames = [np.random.default_rng(k).normal(size=(150 + 10 * k, 3)) for k in range(12)]
    np.savez(tmp_path / "s.npz", **{f"points_{k}": f for k, f in enumerate(frames)})
    seq = load_sequence(tmp_path / "s.npz")
    assert [len(f) for f in seq.frames] == [150 + 10 * k for k in range(12)]
    assert seq.names[:3] == ["points_0", "points_1", "points_2"]
    assert seq.names[-1] == "points_11"


def test_ply_with_quads_and_extra_properties(tmp_path):
    from plyfile import PlyData, PlyElement

    g = np.stack(np.meshgrid(np.arange(12.0), np.arange(12.0)), -1).reshape(-1, 2)
    vert = np.zeros(len(g), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "u1")])
    vert["x"], vert["y"] = g[:, 0], g[:, 1]
    quads = [[r * 12 + c, r * 12 + c + 1, r * 12 + c + 13, r * 12 + c + 12]
             for r in range(11) for c in range(11)]
    face = np.array([(q,) for q in quads], dtype=[("vertex_indices", "i4", (4,))])
    for k in range(2):
        PlyData([PlyElement.describe(vert, "vertex"), PlyElement.describe(face, "face")],
                text=bool(k)).write(str(tmp_path / f"q{k}.ply"))
    seq = load_sequence(tmp_path, options=LoadOptions(surface_points=400))
    assert seq.gt_faces.shape == (2 * 121, 3)
    assert np.allclose(seq.frames[0][:, 2], 0) and seq.frames[0][:, :2].max() <= 11


def test_subsampling_and_dropping_nonfinite_are_reported():
    frames = rand_frames(3, 12_000)
    frames[1][:5] = np.nan
    seq = load_sequence_from_files(
        [(f"f{k}.npy", _npy(f)) for k, f in enumerate(frames)],
        limits=SequenceLimits(working_points=5000),
        options=LoadOptions(drop_nonfinite=True),
    )
    assert [len(f) for f in seq.frames] == [5000] * 3
    assert all(np.isfinite(f).all() for f in seq.frames)
    assert any("dropped 5 points" in n for n in seq.notes)
    assert any("subsampled 3 of 3 frames" in n for n in seq.notes)
    full = load_sequence_from_files([(f"f{k}.npy", _npy(f)) for k, f in enumerate(frames[:1] * 2)],
                                    options=LoadOptions(subsample=False))
    assert len(full.frames[0]) == 12_000 and not full.notes


def test_hidden_and_system_files_are_ignored(tmp_path, written):
    d = tmp_path / "frames"
    d.mkdir()
    for p in sorted(written["xyz"].iterdir())[:3]:
        (d / p.name).write_bytes(p.read_bytes())
    (d / ".DS_Store").write_bytes(b"\x00\x01junk")
    (d / "._frame_1.xyz").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    (d / "__MACOSX").mkdir()
    (d / "__MACOSX" / "frame_1.xyz").write_text("garbage")
    assert len(load_sequence(d)) == 3


# ----------------------------------------------------------------------------- natural sort


def test_natural_sort():
    names = ["frame10.ply", "frame2.ply", "Frame1.ply", "frame_001_b.ply", "frame_001_a.ply",
             "frame100.ply", "frame9.ply"]
    assert natural_sorted(names) == ["Frame1.ply", "frame2.ply", "frame9.ply", "frame10.ply",
                                     "frame100.ply", "frame_001_a.ply", "frame_001_b.ply"]
    assert natural_sorted(["s/10/a.ply", "s/9/a.ply", "s/9/b.ply"]) == [
        "s/9/a.ply", "s/9/b.ply", "s/10/a.ply"]


# ----------------------------------------------------------------------------- validation errors


def _npy(a) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def _err(fn, *args, **kwargs) -> str:
    with pytest.raises(SequenceError) as info:
        fn(*args, **kwargs)
    return str(info.value)


def test_validate_returns_float32():
    frames = [f.astype(np.float64) for f in rand_frames()] + [np.arange(600).reshape(200, 3)]
    out = validate_frames(frames)
    assert all(f.dtype == np.float32 and f.flags.c_contiguous for f in out)
    stacked = np.random.default_rng(0).normal(size=(2, 150, 3))
    assert len(validate_frames(stacked)) == 2


@pytest.mark.parametrize(
    ("frames", "limits", "expected"),
    [
        (rand_frames(1), None, "too few frames (1; at least 2"),
        (rand_frames(6), SequenceLimits(max_frames=5), "too many frames (6; at most 5"),
        ([*rand_frames(2), rand_frames(1, 50)[0]], None, "frame 2 (c.ply): too few points (50"),
        (rand_frames(2, 300), SequenceLimits(max_points=250),
         "frame 0 (a.ply): too many points (300"),
        ([rand_frames(1)[0], np.zeros((0, 3))], None, "frame 1 (b.ply): empty frame"),
        ([rand_frames(1)[0], np.ones((200, 3))], None, "frame 1 (b.ply): all 200 points are "
         "identical"),
        ([rand_frames(1)[0], np.ones((200, 2))], None, "frame 1 (b.ply): expected an array of "
         "shape (N, 3), got shape (200, 2)"),
        ([rand_frames(1)[0], np.ones((2, 200, 3))], None, "got shape (2, 200, 3)"),
        ([rand_frames(1)[0], np.array([["a", "b", "c"]] * 200)], None, "must be numbers"),
        ([rand_frames(1)[0], np.full((200, 3), 1e300)], None, "too large for float32"),
        ([rand_frames(1)[0], [[1, 2], [3, 4, 5]]], None, "frame 1 (b.ply): not an array"),
        ([rand_frames(1)[0], None], None, "frame 1 (b.ply): no points"),
        (rand_frames(2, 200) + rand_frames(1, 300), SequenceLimits(allow_mixed_sizes=False),
         "frame 2 (c.ply): has 300 points but frame 0 has 200; mixed frame sizes"),
        ("not frames", None, "expected a list of frames"),
    ],
)
def test_validation_errors(frames, limits, expected):
    msg = _err(validate_frames, frames, limits, source="scan", names=["a.ply", "b.ply", "c.ply"])
    assert msg.startswith("scan")
    assert expected in msg


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_nonfinite_values_named(bad):
    f = rand_frames(2)
    f[1][17, 2] = float(bad) if bad == "nan" else -np.inf
    msg = _err(validate_frames, f, names=["a.npy", "b.npy"])
    assert "frame 1 (b.npy)" in msg and "first at row 17" in msg
    assert ("NaN" if bad == "nan" else "infinite") in msg


def test_limits_are_checked():
    with pytest.raises(ValueError, match="min_points"):
        SequenceLimits(min_points=0)
    with pytest.raises(ValueError, match="min_frames is larger"):
        SequenceLimits(min_frames=5, max_frames=3)
    with pytest.raises(ValueError, match="mesh_points"):
        LoadOptions(mesh_points="faces")


def test_file_errors_name_the_file():
    truncated = (b"ply\nformat binary_little_endian 1.0\nelement vertex 9\nproperty float x\n"
                 b"property float y\nproperty float z\nend_header\n\x00\x01")
    objects = _npy(np.array([np.zeros(3), "x"], dtype=object))
    cases = {
        "f1.ply": (truncated, "f1.ply: not a readable PLY"),
        "f2.ply": (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float q\nend_header\n1\n",
                   "f2.ply: PLY vertices lack the properties ['x', 'y', 'z']"),
        "f2.xyz": (b"1 2\n3 4\n", "f2.xyz: expected at least 3 columns"),
        "f3.xyz": (b"1 2 x\n", "f3.xyz: not x y z numbers"),
        "f4.npy": (_npy(np.zeros((5, 4))), "f4.npy: a frame NPY must have shape (N, 3)"),
        "f5.npy": (objects, "f5.npy: holds Python objects"),
        "f6.pcd": (b"# .PCD v0.7\nnonsense", "f6.pcd: not a readable PCD"),
        "f7.las": (b"LASF" + b"\x00" * 50, "f7.las: not a readable LAS/LAZ"),
        "f9.xyz": (b"# only a comment\n", "f9.xyz: empty frame"),
        "f10.xyz": (bytes([0xFF, 0xFE, 0x00]), "f10.xyz: not a text file"),
    }
    for name, (data, expected) in cases.items():
        files = [(name, data), (name.replace(".", "_b."), data)]
        msg = _err(load_sequence_from_files, files)
        assert expected in msg, (name, msg)


def test_structural_errors(tmp_path, written):
    msg = _err(load_sequence_from_files, [("a.ply", b"x"), ("b.json", b"{}")])
    assert "unsupported file type(s): b.json" in msg
    msg = _err(load_sequence_from_files, [("a.ply", b"x"), ("b.obj", b"x")])
    assert "mixed formats" in msg and "a.ply" in msg and "b.obj" in msg
    assert "duplicate frame names" in _err(load_sequence_from_files, [("a.ply", b"x")] * 2)
    assert "upload it on its own" in _err(load_sequence_from_files,
                                          [("a.zip", b"x"), ("b.ply", b"x")])
    assert "no files" in _err(load_sequence_from_files, [])
    assert "no such file" in _err(load_sequence, tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    assert "no frame files found" in _err(load_sequence, tmp_path / "empty")
    np.save(tmp_path / "one.npy", rand_frames(1)[0])
    assert "an (N, 3) array is a single frame" in _err(load_sequence, tmp_path / "one.npy")
    np.savez(tmp_path / "obj.npz", points=np.array([np.zeros((3, 3)), np.zeros((4, 3))],
                                                   dtype=object))
    assert "points_0, points_1" in _err(load_sequence, tmp_path / "obj.npz")
    np.savez(tmp_path / "flat.npz", points=np.zeros((5, 3)))
    assert "'points' must have shape (T, N, 3)" in _err(load_sequence, tmp_path / "flat.npz")
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04garbage")
    assert "bad.npz" in _err(load_sequence, tmp_path / "bad.npz")
    np.savez(tmp_path / "badmesh.npz", vertices=np.zeros((3, 10, 3)),
             faces=np.array([[0, 1, 99]]))
    assert "face indices out of range" in _err(load_sequence, tmp_path / "badmesh.npz")
    np.savez(tmp_path / "flatmesh.npz", vertices=np.zeros((3, 10, 3)),
             faces=np.array([[0, 1, 2]]))
    assert "zero (or non-finite) surface area" in _err(load_sequence, tmp_path / "flatmesh.npz")
    frames = [(p.name, p) for p in sorted(written["npy"].iterdir())]
    msg = _err(load_sequence_from_files, frames, limits=SequenceLimits(max_frames=4))
    assert "too many frames (11; at most 4" in msg
    msg = _err(load_sequence_from_files, frames, limits=SequenceLimits(max_file_bytes=1000))
    assert "at most 1000 are allowed" in msg
    link = tmp_path / "linked"
    link.mkdir()
    (link / "a.npy").symlink_to(frames[0][1])
    assert "symbolic link" in _err(load_sequence, link)


def test_cleaning_that_empties_frames_is_an_error():
    from solver.cleaning import CleaningOptions

    files = [(f"f{k}.npy", _npy(f + 10)) for k, f in enumerate(rand_frames(2))]
    opts = LoadOptions(cleaning=CleaningOptions(crop_box=((-1, -1, -1), (1, 1, 1))))
    msg = _err(load_sequence_from_files, files, options=opts)
    assert "(after cleaning): frame 0 (f0.npy): empty frame" in msg


# ----------------------------------------------------------------------------- hostile zips


def _zip(members: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as zf:
        for name, data in members.items():
            zf.writestr(zipfile.ZipInfo(name) if name.endswith("/") else name, data)
    return buf.getvalue()


def _frames_zip(**extra: bytes) -> dict[str, bytes]:
    return {**{f"seq/f{k}.npy": _npy(f) for k, f in enumerate(rand_frames(3))}, **extra}


@pytest.mark.parametrize(
    ("name", "expected"),
    [("../evil.npy", "outside the archive"), ("seq/../../evil.npy", "outside the archive"),
     ("/tmp/evil.npy", "absolute path"), ("C:/evil.npy", "absolute path"),
     ("..\\evil.npy", "outside the archive")],
)
def test_zip_traversal_rejected(tmp_path, monkeypatch, name, expected):
    monkeypatch.chdir(tmp_path)
    data = _zip(_frames_zip(**{name: _npy(rand_frames(1)[0])}))
    before = set(tmp_path.parent.iterdir())
    assert expected in _err(load_sequence_from_files, [("upload.zip", data)])
    (tmp_path / "up.zip").write_bytes(data)
    assert expected in _err(load_sequence, tmp_path / "up.zip")
    assert set(tmp_path.parent.iterdir()) == before
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["up.zip"]


def test_zip_bomb_rejected_before_decompressing():
    bomb = _zip(_frames_zip(**{"seq/f9.npy": b"\0" * (64 << 20)}))
    assert len(bomb) < 1 << 20
    msg = _err(load_sequence_from_files, [("bomb.zip", bomb)])
    assert "compression ratio" in msg and "f9.npy" in msg
    # many moderately compressible members: the total cap
    big = _zip(_frames_zip(), compression=zipfile.ZIP_STORED)
    msg = _err(load_sequence_from_files, [("big.zip", big)],
               limits=SequenceLimits(zip_max_uncompressed_bytes=5000))
    assert "expands to more than 5000 bytes" in msg


def test_small_zip_members_get_the_ratio_check_too():
    """A member of 512 KiB that compresses 500:1 is refused like a big one: many such
    members would otherwise expand far past what their archive's size suggests."""
    small = _zip(_frames_zip(**{"seq/f9.npy": b"\0" * (512 << 10)}))
    msg = _err(load_sequence_from_files, [("small.zip", small)])
    assert "compression ratio" in msg and "f9.npy" in msg


def test_reading_stops_at_the_frame_past_the_total_point_limit(tmp_path):
    """max_total_points counts every frame's points before subsampling: the loaders
    stop at the frame that passes it (a folder, a zip), naming it."""
    frames = rand_frames(5, 300)
    for k, f in enumerate(frames):
        write_frame(tmp_path / f"f{k}.npy", f)
    limits = SequenceLimits(max_total_points=1000)
    assert "frame 3 (f3.npy)" in _err(load_sequence, tmp_path, limits=limits)
    data = _zip({f"seq/f{k}.npy": _npy(f) for k, f in enumerate(frames)})
    msg = _err(load_sequence_from_files, [("seq.zip", data)], limits=limits)
    assert "1,200 points" in msg and "1,000 are allowed" in msg
    assert len(load_sequence(tmp_path, limits=SequenceLimits(max_total_points=1500))) == 5


def test_ply_triangles_and_mixed_polygons_read_alike_from_disk_and_bytes(tmp_path):
    """A binary triangle PLY on disk is memory-mapped (faces as one array); one with a
    quad among its triangles, or the same bytes from a zip, take plyfile's general
    reader: the same fan triangles, in the polygons' order."""
    from plyfile import PlyData, PlyElement

    from solver.sequence.formats import read_ply

    vert = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1)],
                    dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    for polys, triangles in (([[0, 1, 2], [0, 2, 4]], [[0, 1, 2], [0, 2, 4]]),
                             ([[0, 1, 4], [0, 1, 2, 3], [1, 2, 4]],
                              [[0, 1, 4], [0, 1, 2], [0, 2, 3], [1, 2, 4]])):
        face = np.empty(len(polys), dtype=[("vertex_indices", "O")])
        for k, p in enumerate(polys):
            face[k] = (np.array(p, dtype=np.int32),)
        path = tmp_path / "m.ply"
        PlyData([PlyElement.describe(vert, "vertex"), PlyElement.describe(face, "face")]
                ).write(str(path))
        for src in (path, path.read_bytes()):
            assert read_ply("m.ply", src).faces.tolist() == triangles


def test_zip_with_lying_size_rejected():
    members = _frames_zip()
    data = bytearray(_zip(members))
    cd = data.find(b"PK\x01\x02")  # first central-directory record: the declared sizes
    real = int.from_bytes(data[cd + 24: cd + 28], "little")
    data[cd + 24: cd + 28] = (real // 4).to_bytes(4, "little")
    msg = _err(load_sequence_from_files, [("lie.zip", bytes(data))])
    assert "corrupt" in msg or "declared size" in msg


def test_zip_with_thousands_of_members_rejected():
    members = {f"m/{k}.xyz": b"0 0 0\n" for k in range(2500)}
    msg = _err(load_sequence_from_files, [("many.zip", _zip(members))])
    assert "2500 members; at most 2000" in msg


def test_zip_symlink_and_garbage_rejected():
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in _frames_zip().items():
            zf.writestr(name, data)
        info = zipfile.ZipInfo("seq/link.npy")
        info.external_attr = 0o120777 << 16
        zf.writestr(info, "/etc/passwd")
    assert "symbolic link" in _err(load_sequence_from_files, [("l.zip", buf.getvalue())])
    assert "not a readable zip" in _err(load_sequence_from_files, [("g.zip", b"PK junk")])


def test_zip_system_files_ignored():
    data = _zip(_frames_zip(**{"__MACOSX/seq/._f0.npy": b"\0\5\26\7", "seq/.DS_Store": b"\0",
                               "seq/": b"", "seq/.hidden.npy": b"junk"}))
    seq = load_sequence_from_files([("ok.zip", data)])
    assert seq.names == ["seq/f0.npy", "seq/f1.npy", "seq/f2.npy"]
    assert seq.format == "zip/npy"


def test_zip_unknown_members():
    data = _zip(_frames_zip(**{"seq/calib.json": b"{}"}))
    assert "calib.json" in _err(load_sequence_from_files, [("u.zip", data)])
    seq = load_sequence_from_files([("u.zip", data)], options=LoadOptions(ignore_unknown=True))
    assert len(seq) == 3 and any("ignored 1 file" in n for n in seq.notes)


def test_write_frame_unknown_extension(tmp_path):
    with pytest.raises(ValueError, match="no writer"):
        write_frame(tmp_path / "a.stl", np.zeros((3, 3)))


# ----------------------------------------------------------------------------- shared data


@pytest.mark.shared_data
def test_shared_mesh_sequences_load_with_ground_truth(shared_data):
    paths = sorted(shared_data.glob("*.npz"))
    assert paths, f"no .npz in {shared_data}"
    for path in paths:
        with np.load(path) as d:
            vertices, faces, names = d["vertices"], d["faces"], list(d["frame_names"])
        seq = load_sequence(path, options=LoadOptions(surface_points=2000))
        assert len(seq) == len(vertices), path.name
        assert seq.names == [str(n) for n in names]
        np.testing.assert_array_equal(seq.gt_vertices, vertices)
        np.testing.assert_array_equal(seq.gt_faces, faces)
        assert all(f.shape == (2000, 3) and f.dtype == np.float32 for f in seq.frames)
        lo, hi = vertices[-1].min(0), vertices[-1].max(0)
        assert (seq.frames[-1] >= lo - 1e-4).all() and (seq.frames[-1] <= hi + 1e-4).all()


def test_input_modules_do_not_import_torch():
    import subprocess
    import sys

    code = ("import sys, solver.sequence, solver.samples, solver.cleaning; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_laz_is_compressed(written):
    if "laz" not in written:
        pytest.skip("no LAZ backend")
    las = sorted(written["las"].iterdir())[0].stat().st_size
    laz = sorted(written["laz"].iterdir())[0].stat().st_size
    assert laz < las


def test_corrupt_files_raise_only_sequence_errors(written):
    """Truncated or bit-flipped files of every format fail with SequenceError (HTTP 4xx), never
    with another exception type."""
    rng = np.random.default_rng(0)
    labels = [k for k in ("ply", "ply_ascii", "obj", "xyz", "npy", "pcd", "las", "laz",
                          "mesh_ply", "mesh_obj") if k in written]
    for label in labels:
        files = sorted(written[label].iterdir())[:2]
        good = files[1].read_bytes()
        data = files[0].read_bytes()
        variants = [data[: len(data) // 2], data[:40], b"", rng.bytes(300)]
        for _ in range(6):
            flipped = bytearray(data)
            pos = rng.integers(0, min(len(data), 400), size=4)
            flipped[pos[0]:pos[0] + 1] = bytes([int(rng.integers(0, 256))])
            for p in pos[1:]:
                flipped[p] ^= 0xFF
            variants.append(bytes(flipped))
        for v in variants:
            with contextlib.suppress(SequenceError):
                load_sequence_from_files([(files[0].name, v), (files[1].name, good)])
    for label in ("zip", "npz", "ground_truth", "npy_sequence"):
        data = written[label].read_bytes()
        for v in (data[: len(data) // 2], data[:-30], rng.bytes(200)):
            with contextlib.suppress(SequenceError):
                load_sequence_from_files([(written[label].name, v)])


def test_las_header_with_impossible_record_count_is_refused_fast(written):
    import time

    files = sorted(written["las"].iterdir())
    data = bytearray(files[0].read_bytes())
    data[100:104] = (16_711_680).to_bytes(4, "little")  # number of VLRs (laspy would spin)
    start = time.perf_counter()
    msg = _err(load_sequence_from_files, [(files[0].name, bytes(data)),
                                          (files[1].name, files[1].read_bytes())])
    assert "16711680 variable-length records cannot fit" in msg
    assert time.perf_counter() - start < 5
    data = files[0].read_bytes()
    assert "truncated LAS file" in _err(load_sequence_from_files,
                                        [(files[0].name, data[:-100]), (files[1].name, data)])
