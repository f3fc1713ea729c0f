"""solver.gltf: per-frame and animated GLBs, read back by trimesh, pygltflib and the
Khronos glTF validator (npm gltf-validator in tests/gltf_validator, installed by
scripts/setup.sh)."""

from __future__ import annotations

import io
import json
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import trimesh
from conftest import ROOT, require

from solver.gltf import (
    ATLAS_MARGIN,
    CHECKS,
    TEXTURE_SIZE,
    animation_glb,
    atlas_uv,
    frame_glb,
    grid_mesh,
    patch_colors,
    vertex_normals,
)

VALIDATOR_DIR = ROOT / "tests" / "gltf_validator"


def sphere_patches(n_frames: int, res: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """A deforming cube-sphere: 6 smooth patches plus one collapsed (NaN) patch.

    Returns grid (T, 7, R, R, 3) float32, uv_axis (R,), patch_ok (7,) with patch 3
    collapsed. Each frame is the unit sphere scaled anisotropically and bumped by a
    travelling wave, so consecutive frames differ smoothly.
    """
    rng = np.random.default_rng(seed)
    uv_axis = np.linspace(0.0, 1.0, res, dtype=np.float32)
    a, b = np.meshgrid(2.0 * uv_axis - 1.0, 2.0 * uv_axis - 1.0, indexing="ij")
    one = np.ones_like(a)
    faces = [np.stack(f, -1) for f in ((one, a, b), (-one, b, a), (a, one, b), (b, -one, a),
                                       (a, b, one), (b, a, -one))]
    cube = np.stack(faces)                                   # (6, R, R, 3)
    sphere = cube / np.linalg.norm(cube, axis=-1, keepdims=True)
    scale = 1.0 + 0.1 * rng.standard_normal(3)
    grid = np.empty((n_frames, 7, res, res, 3), np.float32)
    for t in range(n_frames):
        phase = 2.0 * np.pi * t / max(n_frames, 2)
        bump = 1.0 + 0.15 * np.sin(3.0 * sphere[..., 0] + phase) * np.cos(2.0 * sphere[..., 2])
        shape = sphere * bump[..., None] * scale * (1.0 + 0.2 * np.sin(phase))
        grid[t, :3] = shape[:3]
        grid[t, 3] = np.nan                                  # collapsed: ignored
        grid[t, 4:] = shape[3:]
    patch_ok = np.array([True, True, True, False, True, True, True])
    return grid, uv_axis, patch_ok


def load_gltf(data: bytes) -> pygltflib.GLTF2:
    return pygltflib.GLTF2.load_from_bytes(data)


def accessor_array(gltf: pygltflib.GLTF2, index: int) -> np.ndarray:
    """Decode accessor `index` of a GLB read by pygltflib into an (N, k) or (N,) array."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    assert view.byteStride in (None, 0), "writer uses tightly packed views"
    dtype = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}[acc.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    blob = gltf.binary_blob()
    arr = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=start)
    return arr if width == 1 else arr.reshape(acc.count, width)


def decode_png(data: bytes) -> np.ndarray:
    """Minimal independent PNG reader for 8-bit RGB, checking signature and CRCs."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        assert zlib.crc32(kind + body) & 0xFFFFFFFF == crc, f"bad CRC in {kind!r}"
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, color, _, _, interlace = header
    assert (depth, color, interlace) == (8, 2, 0)
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + 3 * width)
    assert np.all(raw[:, 0] == 0), "this reader handles filter type 0 only"
    return raw[:, 1:].reshape(height, width, 3)


def embedded_image(gltf: pygltflib.GLTF2) -> np.ndarray:
    view = gltf.bufferViews[gltf.images[0].bufferView]
    start = view.byteOffset or 0
    return decode_png(gltf.binary_blob()[start:start + view.byteLength])


def run_validator(paths: list[Path]) -> list[dict]:
    """Run the Khronos validator on files; print its warnings; return the reports."""
    node = shutil.which("node")
    require(node is not None, "node is not installed (needed for the Khronos glTF validator)")
    require((VALIDATOR_DIR / "node_modules" / "gltf-validator").is_dir(),
            "npm gltf-validator is not installed in tests/gltf_validator (run scripts/setup.sh)")
    proc = subprocess.run([node, str(VALIDATOR_DIR / "validate.mjs"), *map(str, paths)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, f"validator failed: {proc.stderr}\n{proc.stdout[:2000]}"
    reports = json.loads(proc.stdout)
    for report in reports:
        for message in report["messages"]:
            if message["severity"] >= 1:
                print(f"{Path(report['file']).name}: severity {message['severity']}: "
                      f"{message['code']} {message['message']} at {message.get('pointer')}")
    return reports


# ---------------------------------------------------------------------------
# mesh layout


def test_grid_mesh_layout() -> None:
    grid, uv_axis, ok = sphere_patches(1, 5)
    vertices, faces, uv, patch = grid_mesh(grid[0], uv_axis, ok)
    res, n_ok = 5, 6
    assert vertices.shape == (n_ok * res * res, 3) and vertices.dtype == np.float32
    assert faces.shape == (2 * n_ok * (res - 1) ** 2, 3)
    assert uv.shape == (len(vertices), 2) and patch.shape == (len(vertices),)
    assert np.isfinite(vertices).all()  # the collapsed NaN patch is left out
    assert sorted(set(patch.tolist())) == [0, 1, 2, 4, 5, 6]
    # vertex (i, j) of the q-th kept patch is grid[p, i, j] with uv (uv_axis[i], uv_axis[j])
    for q, p in enumerate([0, 1, 2, 4, 5, 6]):
        for i, j in [(0, 0), (1, 3), (4, 2)]:
            index = q * res * res + i * res + j
            np.testing.assert_array_equal(vertices[index], grid[0, p, i, j])
            np.testing.assert_array_equal(uv[index], [uv_axis[i], uv_axis[j]])
            assert patch[index] == p
    # each triangle stays inside one patch, and the cells are covered exactly once
    assert np.all(patch[faces].min(axis=1) == patch[faces].max(axis=1))
    assert len(np.unique(np.sort(faces, axis=1), axis=0)) == len(faces)


def test_faces_and_normals_follow_du_cross_dv() -> None:
    # a flat patch with u along +x and v along +y: normals must be +z everywhere
    res = 4
    axis = np.linspace(0, 1, res, dtype=np.float32)
    u, v = np.meshgrid(axis, axis, indexing="ij")
    plane = np.stack([2 * u, 3 * v, np.zeros_like(u)], -1)[None]
    vertices, faces, _, _ = grid_mesh(plane, axis, np.array([True]))
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(face_n[:, 2] > 0) and np.allclose(face_n[:, :2], 0)
    np.testing.assert_allclose(vertex_normals(vertices, faces), [[0, 0, 1]] * len(vertices),
                               atol=1e-7)
    # a sphere patch set: unit normals, mostly parallel to the position (up to sign)
    grid, uv_axis, ok = sphere_patches(1, 9)
    vertices, faces, _, _ = grid_mesh(grid[0], uv_axis, ok)
    normals = vertex_normals(vertices, faces)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    cosine = np.abs(np.sum(normals * vertices, axis=1)) / np.linalg.norm(vertices, axis=1)
    assert np.median(cosine) > 0.95


# ---------------------------------------------------------------------------
# per-frame GLB


def test_frame_glb_reads_back_in_trimesh_and_pygltflib() -> None:
    grid, uv_axis, ok = sphere_patches(2, 6)
    data = frame_glb(grid[1], uv_axis, ok)
    vertices, faces, uv, patch = grid_mesh(grid[1], uv_axis, ok)

    scene = trimesh.load(io.BytesIO(data), file_type="glb", process=False)
    (mesh,) = scene.geometry.values()
    np.testing.assert_array_equal(np.asarray(mesh.vertices, np.float32), vertices)
    np.testing.assert_array_equal(mesh.faces, faces)
    tex0 = atlas_uv(uv, patch, len(ok))
    # trimesh flips t into OpenGL's v-up convention
    np.testing.assert_allclose(mesh.visual.uv[:, 0], tex0[:, 0], atol=1e-6)
    np.testing.assert_allclose(mesh.visual.uv[:, 1], 1.0 - tex0[:, 1], atol=1e-6)

    gltf = load_gltf(data)
    (prim,) = gltf.meshes[0].primitives
    attrs = prim.attributes
    assert attrs.TEXCOORD_0 is not None and attrs.TEXCOORD_1 is not None
    np.testing.assert_array_equal(accessor_array(gltf, attrs.POSITION), vertices)
    np.testing.assert_array_equal(accessor_array(gltf, attrs.TEXCOORD_1), uv)
    np.testing.assert_array_equal(accessor_array(gltf, attrs.TEXCOORD_0), tex0)
    patch_attr = json.loads(gltf.to_json())["meshes"][0]["primitives"][0]["attributes"]["_PATCH"]
    np.testing.assert_array_equal(accessor_array(gltf, patch_attr), patch.astype(np.float32))
    normals = accessor_array(gltf, attrs.NORMAL)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    pos = gltf.accessors[attrs.POSITION]
    assert pos.min == vertices.min(axis=0).tolist() and pos.max == vertices.max(axis=0).tolist()
    np.testing.assert_array_equal(accessor_array(gltf, prim.indices).reshape(-1, 3), faces)
    assert gltf.materials[0].doubleSided is True
    assert gltf.materials[0].pbrMetallicRoughness.baseColorTexture.index == 0
    extras = gltf.meshes[0].extras["tcsr"]
    assert extras["patches"] == 7 and extras["resolution"] == 6
    assert extras["patch_ok"] == ok.tolist() and len(extras["patch_colors"]) == 7


def test_texture_atlas_gives_each_patch_its_own_checkerboard() -> None:
    grid, uv_axis, ok = sphere_patches(1, 4)
    gltf = load_gltf(frame_glb(grid[0], uv_axis, ok))
    image = embedded_image(gltf)
    assert image.shape == (TEXTURE_SIZE, TEXTURE_SIZE, 3)
    colors = patch_colors(7)
    light, dark = np.rint((0.35 * colors + 0.65) * 255), np.rint(0.75 * colors * 255)
    # sample the texture (nearest texel) at the centre of every checker square of every patch
    centres = (np.arange(CHECKS) + 0.5) / CHECKS
    cu, cv = np.meshgrid(centres, centres, indexing="ij")
    uv = np.stack([cu.ravel(), cv.ravel()], 1)
    parity = (np.arange(CHECKS)[:, None] + np.arange(CHECKS)[None, :]).ravel() % 2
    tiles = set()
    for p in range(7):
        st = atlas_uv(uv, np.full(len(uv), p), 7)
        texel = image[(st[:, 1] * TEXTURE_SIZE).astype(int), (st[:, 0] * TEXTURE_SIZE).astype(int)]
        expected = np.where(parity[:, None] == 1, dark[p], light[p])
        np.testing.assert_array_equal(texel, expected)
        tiles.add(tuple(np.floor(st[0] * 3).astype(int)))
        # the tile's content stays inside its tile, margin included
        corners = atlas_uv(np.array([[0, 0], [1, 1]]), np.array([p, p]), 7)
        assert np.all(np.floor(corners * 3 + 1e-9) == np.floor(corners[0] * 3))
        assert np.all((corners * 3) % 1 >= ATLAS_MARGIN - 1e-6)
    assert len(tiles) == 7  # one region per patch


# ---------------------------------------------------------------------------
# animated GLB


@pytest.mark.parametrize("interpolation", ["STEP", "LINEAR"])
def test_animation_glb_morph_targets_and_sampler(interpolation: str) -> None:
    n_frames, fps = 100, 12.5
    grid, uv_axis, ok = sphere_patches(n_frames, 4)
    data = animation_glb(grid, uv_axis, ok, fps=fps, interpolation=interpolation)
    gltf = load_gltf(data)
    (mesh,) = gltf.meshes
    (prim,) = mesh.primitives
    assert len(prim.targets) == n_frames
    assert mesh.weights == [1.0] + [0.0] * (n_frames - 1)
    assert mesh.extras["targetNames"] == [f"frame_{k:03d}" for k in range(n_frames)]
    assert mesh.extras["tcsr"]["frames"] == n_frames and mesh.extras["tcsr"]["fps"] == fps

    base = accessor_array(gltf, prim.attributes.POSITION)
    kept = grid[:, ok].reshape(n_frames, -1, 3)
    np.testing.assert_array_equal(base, kept[0])
    for k in (0, 1, 50, n_frames - 1):
        target = prim.targets[k]
        acc = gltf.accessors[target["POSITION"]]
        delta = accessor_array(gltf, target["POSITION"])
        assert acc.min is not None and acc.max is not None
        assert acc.min == delta.min(axis=0).tolist() and acc.max == delta.max(axis=0).tolist()
        np.testing.assert_allclose(base + delta, kept[k], atol=1e-6)
        normals = accessor_array(gltf, prim.attributes.NORMAL) + accessor_array(
            gltf, target["NORMAL"])
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)

    (animation,) = gltf.animations
    (channel,) = animation.channels
    assert channel.target.node == 0 and channel.target.path == "weights"
    sampler = animation.samplers[channel.sampler]
    assert sampler.interpolation == interpolation
    keys = n_frames + 1 if interpolation == "STEP" else n_frames
    times = accessor_array(gltf, sampler.input)
    np.testing.assert_allclose(times, np.arange(keys) / fps, rtol=1e-6)
    t_acc = gltf.accessors[sampler.input]
    assert t_acc.min == [0.0] and t_acc.max == [float(times[-1])]
    weights = accessor_array(gltf, sampler.output).reshape(keys, n_frames)
    expected = np.zeros((keys, n_frames), np.float32)
    expected[np.arange(keys), np.minimum(np.arange(keys), n_frames - 1)] = 1
    np.testing.assert_array_equal(weights, expected)

    # trimesh reads the base geometry (frame 0) and ignores the targets
    scene = trimesh.load(io.BytesIO(data), file_type="glb", process=False)
    (tm,) = scene.geometry.values()
    np.testing.assert_array_equal(np.asarray(tm.vertices, np.float32), kept[0])


def test_animation_size_for_100_frames_10_patches_r24() -> None:
    # the size the module docstring states, and the half without NORMAL deltas
    rng = np.random.default_rng(1)
    uv_axis = np.linspace(0, 1, 24, dtype=np.float32)
    base = rng.standard_normal((1, 10, 24, 24, 3)).astype(np.float32)
    grid = base + 0.01 * rng.standard_normal((100, 1, 1, 1, 3)).astype(np.float32)
    ok = np.ones(10, bool)
    full = len(animation_glb(grid, uv_axis, ok))
    light = len(animation_glb(grid, uv_axis, ok, morph_normals=False))
    vertices = 10 * 24 * 24
    assert 100 * vertices * 24 < full < 100 * vertices * 24 + 600_000, full
    assert 100 * vertices * 12 < light < 100 * vertices * 12 + 600_000, light
    print(f"animation GLB T=100 P=10 R=24: {full / 1e6:.2f} MB, "
          f"{light / 1e6:.2f} MB without normal deltas")


# ---------------------------------------------------------------------------
# Khronos validator


def test_khronos_validator_reports_no_errors(tmp_path: Path) -> None:
    grid, uv_axis, ok = sphere_patches(100, 5)
    files = {
        "frame.glb": frame_glb(grid[7], uv_axis, ok),
        "animation_step.glb": animation_glb(grid, uv_axis, ok),
        "animation_linear.glb": animation_glb(grid[:3], uv_axis, ok, fps=30,
                                              interpolation="LINEAR", morph_normals=False),
        "animation_one_frame.glb": animation_glb(grid[:1], uv_axis, ok),
    }
    paths = []
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        paths.append(tmp_path / name)
    reports = run_validator(paths)
    assert len(reports) == len(paths)
    for report in reports:
        name = Path(report["file"]).name
        assert "fatal" not in report, report
        errors = [m for m in report["messages"] if m["severity"] == 0]
        assert report["numErrors"] == 0, f"{name}: {errors}"
        info = report["info"]
        assert info["hasTextures"] and info["totalVertexCount"] == 6 * 25
        assert info["resources"][1]["image"]["width"] == TEXTURE_SIZE
        assert info["hasMorphTargets"] == name.startswith("animation")
        assert info["animationCount"] == int(name.startswith("animation"))


def test_validator_catches_a_broken_file(tmp_path: Path) -> None:
    # the validator check itself can fail: a GLB whose POSITION max is wrong
    grid, uv_axis, ok = sphere_patches(1, 4)
    data = frame_glb(grid[0], uv_axis, ok)
    (json_len,) = struct.unpack("<I", data[12:16])
    doc = json.loads(data[20:20 + json_len])
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["max"] = [9, 9, 9]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + json_len:]
    broken = struct.pack("<4sII", b"glTF", 2, 20 + len(text) + len(rest)) + struct.pack(
        "<I4s", len(text), b"JSON") + text + rest
    (tmp_path / "broken.glb").write_bytes(broken)
    (report,) = run_validator([tmp_path / "broken.glb"])
    assert report["numErrors"] > 0
    assert any(m["code"] == "ACCESSOR_MAX_MISMATCH" for m in report["messages"])


# ---------------------------------------------------------------------------
# bad input


def _ok_inputs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    grid, uv_axis, ok = sphere_patches(3, 4)
    return grid, uv_axis, ok


@pytest.mark.parametrize(("change", "message"), [
    (lambda g, u, p: (g[..., :2], u, p), "shape"),
    (lambda g, u, p: (g[:, :, :, :3], u, p), "shape"),
    (lambda g, u, p: (g[None], u, p), "shape"),
    (lambda g, u, p: (g[:, :, :1, :1], u[:1], p), "at least 2"),
    (lambda g, u, p: (g.astype(str), u, p), "numeric"),
    (lambda g, u, p: (g, u[:3], p), "uv_axis must have shape"),
    (lambda g, u, p: (g, u[::-1], p), "increasing"),
    (lambda g, u, p: (g, u * 2, p), "[0, 1]"),
    (lambda g, u, p: (g, u, p[:3]), "patch_ok must have shape"),
    (lambda g, u, p: (g, u, np.where(p, 2, 0)), "boolean"),
    (lambda g, u, p: (g, u, np.zeros_like(p)), "every patch is collapsed"),
])
def test_bad_inputs_name_the_problem(change, message: str) -> None:
    grid, uv_axis, ok = _ok_inputs()
    g, u, p = change(grid, uv_axis, ok)
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        animation_glb(g, u, p)
    if g.ndim == 5 and g.shape[0] > 0:
        with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
            frame_glb(g[0], u, p)


def test_nan_in_a_kept_patch_is_named_and_nan_in_a_collapsed_one_is_ignored() -> None:
    grid, uv_axis, ok = _ok_inputs()
    assert np.isnan(grid[:, 3]).all() and not ok[3]
    frame_glb(grid[0], uv_axis, ok)  # collapsed patch 3 is NaN: fine
    grid[2, 5, 1, 1, 0] = np.nan
    with pytest.raises(ValueError, match=r"NaN.*frame 2, patch 5"):
        animation_glb(grid, uv_axis, ok)
    with pytest.raises(ValueError, match=r"NaN.*patch 5"):
        frame_glb(grid[2], uv_axis, ok)
    with pytest.raises(ValueError, match="NaN"):
        grid_mesh(grid[2], uv_axis, ok)
    grid[2, 5, 1, 1, 0] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        frame_glb(grid[2], uv_axis, ok)


@pytest.mark.parametrize("fps", [0, -1.0, float("nan"), float("inf"), "10", True])
def test_bad_fps(fps: object) -> None:
    grid, uv_axis, ok = _ok_inputs()
    with pytest.raises(ValueError, match="fps"):
        animation_glb(grid, uv_axis, ok, fps=fps)


def test_bad_interpolation() -> None:
    grid, uv_axis, ok = _ok_inputs()
    with pytest.raises(ValueError, match="interpolation"):
        animation_glb(grid, uv_axis, ok, interpolation="CUBICSPLINE")


# ---------------------------------------------------------------------------
# three.js's GLTFLoader (from web/node_modules, installed by scripts/setup.sh)


def run_three(path: Path, times: list[float]) -> dict:
    """Load a GLB with three.js's GLTFLoader in node and play it at the given times."""
    node = shutil.which("node")
    three = ROOT / "web" / "node_modules" / "three"
    require(node is not None, "node is not installed (needed to load GLBs with three.js)")
    require((three / "examples" / "jsm" / "loaders" / "GLTFLoader.js").is_file(),
            "three.js is not installed in web/node_modules (run scripts/setup.sh)")
    proc = subprocess.run([node, str(VALIDATOR_DIR / "three_check.mjs"), str(three), str(path),
                           *map(str, times)], capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, f"three.js could not load {path.name}: {proc.stderr[-2000:]}"
    return json.loads(proc.stdout)


@pytest.mark.parametrize("interpolation", ["STEP", "LINEAR"])
def test_three_gltfloader_plays_100_morph_targets(tmp_path: Path, interpolation: str) -> None:
    n_frames, fps = 100, 10.0
    grid, uv_axis, ok = sphere_patches(n_frames, 4)
    path = tmp_path / "animation.glb"
    path.write_bytes(animation_glb(grid, uv_axis, ok, fps=fps, interpolation=interpolation))
    frames = [0, 1, 37, 98, 99]
    mid = [(k + 0.5) / fps for k in frames]
    out = run_three(path, [*mid, 0.3 / fps])
    assert out["meshCount"] == 1 and out["vertexCount"] == 6 * 16
    assert out["attributes"] == ["_patch", "normal", "position", "uv", "uv1"]
    assert out["morphPositionCount"] == n_frames and out["morphNormalCount"] == n_frames
    assert out["morphTargetsRelative"] is True and out["dictionarySize"] == n_frames
    assert out["influences"] == [1.0] + [0.0] * (n_frames - 1)
    assert out["userData"]["tcsr"]["frames"] == n_frames and out["doubleSided"]
    (clip,) = out["animations"]
    (track,) = clip["tracks"]
    assert track["name"].endswith(".morphTargetInfluences")
    assert track["discrete"] == (interpolation == "STEP")
    played = [np.array(p["influences"]) for p in out["played"]]
    if interpolation == "STEP":
        assert clip["duration"] == pytest.approx(n_frames / fps)
        for k, weights in zip(frames, played, strict=False):
            assert np.argmax(weights) == k and weights[k] == 1 and weights.sum() == 1
    else:
        assert clip["duration"] == pytest.approx((n_frames - 1) / fps)
        for k, weights in zip(frames[:-1], played, strict=False):  # halfway to frame k + 1
            np.testing.assert_allclose(weights[k:k + 2], [0.5, 0.5], atol=1e-5)
            assert weights.sum() == pytest.approx(1.0)
        np.testing.assert_allclose(played[-1][:2], [0.7, 0.3], atol=1e-5)


def test_three_gltfloader_reads_frame_glb(tmp_path: Path) -> None:
    grid, uv_axis, ok = sphere_patches(1, 4)
    path = tmp_path / "frame.glb"
    path.write_bytes(frame_glb(grid[0], uv_axis, ok))
    out = run_three(path, [])
    assert out["vertexCount"] == 6 * 16 and out["morphPositionCount"] == 0
    assert out["animations"] == [] and out["userData"]["tcsr"]["patch_ok"] == ok.tolist()
