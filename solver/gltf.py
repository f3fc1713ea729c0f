"""Atlas surfaces as glTF 2.0 binaries (GLB): one file per frame, and one animated file.

Numpy only (no torch, nothing from service/ or worker/). Input is the solver's
`surface.npz` (docs/CONTRACTS.md): `grid` (T, P, R, R, 3) float32, each patch
sampled on a regular R x R grid of the unit square (u along axis 2, v along
axis 3, user coordinates), `uv_axis` (R,) in [0, 1], `patch_ok` (P,) bool.
Collapsed patches (`patch_ok` False) are left out of every mesh; their grid
values are ignored (they may even be NaN).

Mesh layout (both files; `grid_mesh` builds it)
-----------------------------------------------
- One mesh, one triangle primitive. The non-collapsed patches in index order;
  patch p contributes R*R vertices, vertex (i, j) = grid[p, i, j] (i along u,
  j along v) at local index i*R + j, and 2 triangles per grid cell,
  ((i,j), (i+1,j), (i+1,j+1)) and ((i,j), (i+1,j+1), (i,j+1)): counter-clockwise
  in the (u, v) plane, so the face normal is along dX/du x dX/dv. Patches are
  open charts whose orientation is not consistent with their neighbours', so
  the material is double-sided. Vertices are not shared between patches.
- Attributes:
  POSITION   VEC3 float32, metres or whatever the input used (min/max set).
  NORMAL     VEC3 float32, unit, area-weighted average of the adjacent faces'
             normals ((0, 0, 1) where every adjacent face is degenerate).
  TEXCOORD_0 VEC2 float32, the point's place in the checkerboard texture atlas
             (below); the material's base colour texture uses it.
  TEXCOORD_1 VEC2 float32, the raw atlas coordinates (u, v) in [0, 1], for
             "colour by correspondence" (e.g. rgb = (u, v, 0.5)).
  _PATCH     SCALAR float32, the patch index p (exact integers), for "colour by
             patch".
  three.js's GLTFLoader (r170) names them `geometry.attributes.position`,
  `normal`, `uv` (TEXCOORD_0), `uv1` (TEXCOORD_1) and `_patch`.
- Texture atlas: patches are tiles of one square 1024 x 1024 PNG. With
  n = ceil(sqrt(P)) columns, patch p is the tile at column p % n, row p // n
  (row 0 at the image top; glTF texture coordinates start at the top-left),
  and (u, v) maps to TEXCOORD_0 = ((p % n + m + u (1 - 2m)) / n,
  (p // n + m + v (1 - 2m)) / n) with an inset margin m = ATLAS_MARGIN of the
  tile (the checker pattern continues into it, so filtering does not bleed
  the neighbour tile's colours in). Each tile is an 8 x 8 checkerboard in the
  patch's colour (light and dark squares), so the same squares stay on the
  same body parts over a sequence, and patches are told apart by colour.
  Tiles are placed by patch index over all P patches (collapsed ones too),
  so a patch's tile does not move when another patch collapses.
- Extras: `meshes[0].extras.tcsr` = {"patches": P, "resolution": R,
  "patch_ok": [...], "patch_colors": [[r, g, b], ...] (sRGB in 0..1, the
  colours of the tiles, for colour-by-patch), "atlas_columns": n,
  "atlas_margin": m, "texture_size": 1024, "checks": 8}; the animated file adds
  "frames": T, "fps" and "interpolation". three.js copies mesh extras into `mesh.userData`, so
  the viewer reads `mesh.userData.tcsr`.

Animated file (`animation_glb`)
-------------------------------
- The base geometry (POSITION, NORMAL) is frame 0. Morph target k (k = 0..T-1)
  holds POSITION deltas grid[k] - grid[0] (min/max set, as the validator
  requires) and, unless `morph_normals=False`, NORMAL deltas; target 0 is
  all zeros, so that the weight vector is one-hot in every frame.
  `mesh.weights` is one-hot on target 0; `meshes[0].extras.targetNames` are
  "frame_000", ... (three.js's `morphTargetDictionary`, Blender's shape key
  names).
- One animation "frames" with one channel on the node's `weights`. STEP
  interpolation (default): T + 1 keyframes at times k / fps (k = 0..T), the
  weight vector one-hot on frame k (the last key repeats frame T - 1), so
  every frame shows for exactly 1 / fps and the clip lasts T / fps when it
  loops. LINEAR interpolation: T keyframes at k / fps, blending neighbouring
  frames between keys; the clip lasts (T - 1) / fps.
- Viewer (three.js r170, WebGL2 only): GLTFLoader gives `gltf.animations[0]`;
  play it with an AnimationMixer. A frame slider can set
  `mixer.setTime(k / fps)` or write `mesh.morphTargetInfluences` one-hot
  directly. WebGL2 three.js (r133 and later) keeps *all* morph targets in one
  DataArrayTexture (one layer per target) and a `float[T]` influence uniform,
  so any T up to the GPU's MAX_ARRAY_TEXTURE_LAYERS (>= 256 in every WebGL2,
  usually 2048) and vertex-uniform budget (>= 256 vectors) is drawn with no
  "8 active targets" limit; the old WebGL1 path kept only the 8 (4 with
  normals) most influential targets, which one-hot weights also satisfy (at
  most 2 are non-zero, during LINEAR blends). For T > 256 on small GPUs fall
  back to the per-frame GLBs. Bounding boxes: three.js computes the mesh's
  bounds from the base geometry plus the targets, so no culling surprises.
- Size: float32 throughout. For T = 100, P = 10, R = 24 (5,760 vertices,
  10,580 triangles) the file is about 14.2 MB with NORMAL deltas (24 bytes
  per vertex per frame) and 7.3 MB without; the PNG is about 14 kB. The
  service may serve it gzip-compressed.

The GLB container is written here (`_GlbWriter`, a few lines) rather than with
pygltflib: plain JSON dicts are shorter than pygltflib's dataclass tree, we
control the 4-byte alignment of every buffer view and chunk exactly, and the
tests read the files back with pygltflib, trimesh and the Khronos validator,
which is an independent check of the writer (tests/test_gltf.py also loads
and plays them with three.js's GLTFLoader and AnimationMixer in node; Blender
import is not tested here, it relies on the validator-clean core glTF only).
The PNG is likewise written with zlib (no image library is a dependency of
the project).
"""

from __future__ import annotations

import colorsys
import json
import math
import struct
import zlib
from functools import lru_cache

import numpy as np

from solver import __version__

TEXTURE_SIZE = 1024
CHECKS = 8
ATLAS_MARGIN = 1.0 / 32.0

# glTF constants
_FLOAT = 5126
_UINT16 = 5123
_UINT32 = 5125
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}


# ---------------------------------------------------------------------------
# input checks


def _check_surface(grid: object, uv_axis: object, patch_ok: object, ndim: int,
                   name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float32 grid (ndim 4 or 5), uv_axis (R,) float32, patch_ok (P,) bool."""
    grid = np.asarray(grid)
    if not (np.issubdtype(grid.dtype, np.floating) or np.issubdtype(grid.dtype, np.integer)):
        raise ValueError(f"{name} must be a real numeric array, got dtype {grid.dtype}")
    shape_txt = "(P, R, R, 3)" if ndim == 4 else "(T, P, R, R, 3)"
    if grid.ndim != ndim or grid.shape[-1] != 3 or grid.shape[-2] != grid.shape[-3]:
        raise ValueError(f"{name} must have shape {shape_txt}, got {tuple(grid.shape)}")
    if grid.shape[-2] < 2:
        raise ValueError(f"{name}: grid resolution R must be at least 2, got {grid.shape[-2]}")
    if ndim == 5 and grid.shape[0] < 1:
        raise ValueError(f"{name}: needs at least one frame, got T = 0")
    n_patches, res = grid.shape[-4], grid.shape[-2]
    if n_patches < 1:
        raise ValueError(f"{name}: needs at least one patch, got P = 0")

    uv_axis = np.asarray(uv_axis)
    if uv_axis.shape != (res,):
        raise ValueError(f"uv_axis must have shape (R,) = ({res},), got {tuple(uv_axis.shape)}")
    if not np.issubdtype(uv_axis.dtype, np.number) or np.iscomplexobj(uv_axis):
        raise ValueError(f"uv_axis must be a real numeric array, got dtype {uv_axis.dtype}")
    uv_axis = uv_axis.astype(np.float32)
    if not np.all(np.isfinite(uv_axis)):
        raise ValueError("uv_axis contains NaN or infinite values")
    if uv_axis.min() < 0.0 or uv_axis.max() > 1.0:
        raise ValueError(f"uv_axis must lie in [0, 1], got [{uv_axis.min()}, {uv_axis.max()}]")
    if np.any(np.diff(uv_axis) <= 0):
        raise ValueError("uv_axis must be strictly increasing")

    patch_ok = np.asarray(patch_ok)
    if patch_ok.shape != (n_patches,):
        raise ValueError(
            f"patch_ok must have shape (P,) = ({n_patches},), got {tuple(patch_ok.shape)}")
    if patch_ok.dtype != np.bool_:
        if not np.issubdtype(patch_ok.dtype, np.integer) or not np.isin(patch_ok, (0, 1)).all():
            raise ValueError(f"patch_ok must be boolean, got dtype {patch_ok.dtype}")
        patch_ok = patch_ok.astype(bool)
    if not patch_ok.any():
        raise ValueError("patch_ok: every patch is collapsed, there is nothing to mesh")

    grid = grid.astype(np.float32, copy=False)
    kept = grid[..., patch_ok, :, :, :]
    if not np.all(np.isfinite(kept)):
        bad = ~np.isfinite(kept).all(axis=(-1, -2, -3))  # (..., P_ok)
        where = np.argwhere(bad)[0]
        ok_index = np.flatnonzero(patch_ok)
        place = (f"frame {where[0]}, patch {ok_index[where[1]]}" if ndim == 5
                 else f"patch {ok_index[where[0]]}")
        raise ValueError(f"{name} contains NaN or infinite values ({place})")
    if np.abs(kept).max() > 1e30:
        raise ValueError(f"{name} has coordinates beyond float32 range (|x| > 1e30)")
    return grid, uv_axis, patch_ok


# ---------------------------------------------------------------------------
# geometry


@lru_cache(maxsize=16)
def _patch_faces(res: int) -> np.ndarray:
    """(2 (R-1)^2, 3) int64 triangles of one R x R patch, local vertex index i*R + j."""
    i, j = np.meshgrid(np.arange(res - 1), np.arange(res - 1), indexing="ij")
    a = (i * res + j).ravel()
    b = a + res          # (i+1, j)
    c = a + res + 1      # (i+1, j+1)
    d = a + 1            # (i, j+1)
    faces = np.empty((2 * a.size, 3), np.int64)
    faces[0::2] = np.stack([a, b, c], axis=1)
    faces[1::2] = np.stack([a, c, d], axis=1)
    return faces


def grid_mesh(grid_k: np.ndarray, uv_axis: np.ndarray, patch_ok: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Triangle mesh of one frame's non-collapsed patches (layout in the module docstring).

    grid_k (P, R, R, 3), uv_axis (R,), patch_ok (P,) bool. Returns vertices
    (V, 3) float32, faces (F, 3) int64, uv (V, 2) float32 (the raw (u, v) of
    each vertex), patch (V,) int32, with V = P_ok R^2 and F = 2 P_ok (R-1)^2.
    Raises ValueError naming the problem for bad shapes, NaN, or no patch left.
    """
    grid_k, uv_axis, patch_ok = _check_surface(grid_k, uv_axis, patch_ok, 4, "grid_k")
    return _mesh_unchecked(grid_k, uv_axis, patch_ok)


def _mesh_unchecked(grid_k: np.ndarray, uv_axis: np.ndarray, patch_ok: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    res = grid_k.shape[1]
    ok = np.flatnonzero(patch_ok)
    n = res * res
    vertices = np.ascontiguousarray(grid_k[ok].reshape(-1, 3), dtype=np.float32)
    local = _patch_faces(res)
    faces = (local[None] + (np.arange(ok.size) * n)[:, None, None]).reshape(-1, 3)
    uu, vv = np.meshgrid(uv_axis, uv_axis, indexing="ij")
    uv = np.tile(np.stack([uu.ravel(), vv.ravel()], axis=1), (ok.size, 1)).astype(np.float32)
    patch = np.repeat(ok.astype(np.int32), n)
    return vertices, faces, uv, patch


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit normals: area-weighted mean of adjacent face normals.

    Vertices whose adjacent faces are all degenerate get (0, 0, 1).
    """
    v = vertices.astype(np.float64)
    cross = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    acc = np.zeros_like(v)
    for axis in range(3):
        w = np.repeat(cross[:, axis], 3)
        acc[:, axis] = np.bincount(faces.ravel(), weights=w, minlength=len(v))
    norm = np.linalg.norm(acc, axis=1)
    good = norm > 1e-30
    out = np.zeros_like(acc)
    out[good] = acc[good] / norm[good, None]
    out[~good] = (0.0, 0.0, 1.0)
    out = out.astype(np.float32)
    # renormalise in float32 so the stored vectors are unit to float32 precision
    return out / np.linalg.norm(out, axis=1, keepdims=True)


# ---------------------------------------------------------------------------
# texture atlas


def atlas_columns(n_patches: int) -> int:
    """Number of tile columns (and at most rows) of the atlas for P patches."""
    return max(1, math.ceil(math.sqrt(n_patches)))


def atlas_uv(uv: np.ndarray, patch: np.ndarray, n_patches: int) -> np.ndarray:
    """TEXCOORD_0 (V, 2) float32: (u, v) of patch p placed in p's atlas tile."""
    n = atlas_columns(n_patches)
    p = np.asarray(patch, dtype=np.int64)
    origin = np.stack([p % n, p // n], axis=1).astype(np.float64)
    scale = 1.0 - 2.0 * ATLAS_MARGIN
    return ((origin + ATLAS_MARGIN + np.asarray(uv, np.float64) * scale) / n).astype(np.float32)


def patch_colors(n_patches: int) -> np.ndarray:
    """(P, 3) float64 sRGB colours in 0..1, well spread in hue (golden-ratio steps)."""
    hues = (np.arange(n_patches) * 0.618033988749895) % 1.0
    return np.array([colorsys.hsv_to_rgb(h, 0.7, 0.95) for h in hues], dtype=np.float64)


def checker_atlas(n_patches: int, size: int = TEXTURE_SIZE, checks: int = CHECKS) -> np.ndarray:
    """(size, size, 3) uint8 RGB atlas: tile p is a checks x checks checkerboard in p's colour.

    Pixel row r is texture coordinate t = (r + 0.5) / size (glTF: t = 0 at the top).
    """
    n = atlas_columns(n_patches)
    centres = (np.arange(size) + 0.5) / size * n          # in tile units
    tile = np.floor(centres).astype(np.int64)
    local = (centres - tile - ATLAS_MARGIN) / (1.0 - 2.0 * ATLAS_MARGIN)  # (u or v), past 0..1
    square = np.floor(local * checks).astype(np.int64)
    col, row = tile[None, :], tile[:, None]                # image x is s (u), image y is t (v)
    patch = row * n + col                                  # (size, size)
    dark = ((square[None, :] + square[:, None]) % 2) == 1
    colors = patch_colors(n_patches)
    light_c = 0.35 * colors + 0.65                         # pastel
    dark_c = 0.75 * colors                                 # saturated, darker
    image = np.full((size, size, 3), 0.5)
    used = patch < n_patches
    pi = np.where(used, patch, 0)
    image[used] = np.where(dark[used][:, None], dark_c[pi[used]], light_c[pi[used]])
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an (H, W, 3) uint8 RGB image as PNG (8-bit, no filtering, zlib level 9)."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"png_bytes expects an (H, W, 3) image, got {image.shape}")
    h, w, _ = image.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), image.reshape(h, w * 3)], axis=1)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 9)) + chunk(b"IEND", b""))


@lru_cache(maxsize=8)
def _atlas_png(n_patches: int) -> bytes:
    return png_bytes(checker_atlas(n_patches))


# ---------------------------------------------------------------------------
# GLB container


class _GlbWriter:
    """Collects buffer views and accessors in one binary buffer; writes the GLB."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        """Append data (4-byte aligned) as a buffer view; returns its index."""
        self.blob.extend(b"\x00" * (-len(self.blob) % 4))
        entry = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            entry["target"] = target
        self.blob.extend(data)
        self.views.append(entry)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, target: int | None = _ARRAY_BUFFER,
                 minmax: bool = False) -> int:
        """Append a float32 (N, k) / (N,) or uint16/uint32 (N,) array as an accessor."""
        array = np.ascontiguousarray(array)
        if array.dtype == np.float32:
            component = _FLOAT
        elif array.dtype == np.uint16:
            component = _UINT16
        elif array.dtype == np.uint32:
            component = _UINT32
        else:
            raise TypeError(f"unsupported accessor dtype {array.dtype}")
        width = 1 if array.ndim == 1 else array.shape[1]
        entry = {"bufferView": self.view(array.tobytes(), target), "componentType": component,
                 "count": int(array.shape[0]), "type": _TYPES[width]}
        if minmax:
            flat = array.reshape(array.shape[0], width)
            entry["min"] = [_json_number(x) for x in flat.min(axis=0)]
            entry["max"] = [_json_number(x) for x in flat.max(axis=0)]
        self.accessors.append(entry)
        return len(self.accessors) - 1

    def glb(self, document: dict) -> bytes:
        """The GLB: 12-byte header, JSON chunk (space padded), BIN chunk (zero padded)."""
        self.blob.extend(b"\x00" * (-len(self.blob) % 4))
        document = dict(document, bufferViews=self.views, accessors=self.accessors,
                        buffers=[{"byteLength": len(self.blob)}])
        text = json.dumps(document, separators=(",", ":"), allow_nan=False).encode("utf-8")
        text += b" " * (-len(text) % 4)
        total = 12 + 8 + len(text) + 8 + len(self.blob)
        return b"".join([
            struct.pack("<4sII", b"glTF", 2, total),
            struct.pack("<I4s", len(text), b"JSON"), text,
            struct.pack("<I4s", len(self.blob), b"BIN\x00"), bytes(self.blob),
        ])


def _json_number(x: np.generic) -> float | int:
    """A float32/int value as an exact JSON number (float32 -> float64 is exact)."""
    return int(x) if np.issubdtype(type(x), np.integer) else float(x)


# ---------------------------------------------------------------------------
# documents


def _base_primitive(w: _GlbWriter, vertices: np.ndarray, normals: np.ndarray,
                    faces: np.ndarray, uv: np.ndarray, patch: np.ndarray,
                    n_patches: int) -> dict:
    """Accessors for the shared attributes and indices; returns the primitive dict."""
    index_dtype = np.uint16 if len(vertices) <= 65535 else np.uint32
    attributes = {
        "POSITION": w.accessor(vertices.astype(np.float32), minmax=True),
        "NORMAL": w.accessor(normals.astype(np.float32)),
        "TEXCOORD_0": w.accessor(atlas_uv(uv, patch, n_patches)),
        "TEXCOORD_1": w.accessor(uv.astype(np.float32)),
        "_PATCH": w.accessor(patch.astype(np.float32)),
    }
    indices = w.accessor(faces.astype(index_dtype).ravel(), target=_ELEMENT_ARRAY_BUFFER,
                         minmax=False)
    return {"attributes": attributes, "indices": indices, "material": 0, "mode": 4}


def _document(w: _GlbWriter, primitive: dict, n_patches: int, res: int,
              patch_ok: np.ndarray, mesh_extras: dict, name: str) -> dict:
    """The glTF JSON around one mesh: scene, node, material, checker texture."""
    image_view = w.view(_atlas_png(n_patches))
    tcsr = {
        "patches": n_patches, "resolution": res,
        "patch_ok": [bool(x) for x in patch_ok],
        "patch_colors": [[round(float(c), 6) for c in rgb] for rgb in patch_colors(n_patches)],
        "atlas_columns": atlas_columns(n_patches), "atlas_margin": ATLAS_MARGIN,
        "texture_size": TEXTURE_SIZE, "checks": CHECKS,
    }
    tcsr.update(mesh_extras.pop("tcsr", {}))
    return {
        "asset": {"version": "2.0", "generator": f"tcsr {__version__} solver.gltf"},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [{"name": "atlas", "primitives": [primitive],
                    "extras": {**mesh_extras, "tcsr": tcsr}}],
        "materials": [{
            "name": "checker_atlas",
            "pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "texCoord": 0},
                                     "metallicFactor": 0.0, "roughnessFactor": 0.8},
            "doubleSided": True,
        }],
        "textures": [{"sampler": 0, "source": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"name": "checker_atlas", "bufferView": image_view, "mimeType": "image/png"}],
    }


def frame_glb(grid_k: np.ndarray, uv_axis: np.ndarray, patch_ok: np.ndarray) -> bytes:
    """One frame's non-collapsed patches as a textured GLB (layout in the module docstring).

    grid_k (P, R, R, 3) float32 user coordinates, uv_axis (R,), patch_ok (P,) bool.
    Raises ValueError naming the problem for bad shapes, NaN, or no patch left.
    """
    grid_k, uv_axis, patch_ok = _check_surface(grid_k, uv_axis, patch_ok, 4, "grid_k")
    vertices, faces, uv, patch = _mesh_unchecked(grid_k, uv_axis, patch_ok)
    w = _GlbWriter()
    primitive = _base_primitive(w, vertices, vertex_normals(vertices, faces), faces, uv, patch,
                                grid_k.shape[0])
    return w.glb(_document(w, primitive, grid_k.shape[0], grid_k.shape[1], patch_ok, {},
                           "tcsr_frame"))


def animation_glb(grid: np.ndarray, uv_axis: np.ndarray, patch_ok: np.ndarray,
                  fps: float = 10.0, *, interpolation: str = "STEP",
                  morph_normals: bool = True) -> bytes:
    """All T frames as one mesh with T morph targets and an animation over them.

    grid (T, P, R, R, 3) float32 user coordinates, uv_axis (R,), patch_ok (P,)
    bool, fps frames per second (> 0), interpolation "STEP" or "LINEAR",
    morph_normals: also store NORMAL deltas (doubles the size; without them
    the shading keeps frame 0's normals). Layout in the module docstring.
    Raises ValueError naming the problem for bad input.
    """
    grid, uv_axis, patch_ok = _check_surface(grid, uv_axis, patch_ok, 5, "grid")
    if not isinstance(fps, int | float | np.number) or isinstance(fps, bool) \
            or not math.isfinite(float(fps)) or float(fps) <= 0:
        raise ValueError(f"fps must be a positive finite number, got {fps!r}")
    fps = float(fps)
    if interpolation not in ("STEP", "LINEAR"):
        raise ValueError(f"interpolation must be 'STEP' or 'LINEAR', got {interpolation!r}")
    n_frames, n_patches, res = grid.shape[0], grid.shape[1], grid.shape[2]

    vertices, faces, uv, patch = _mesh_unchecked(grid[0], uv_axis, patch_ok)
    normals0 = vertex_normals(vertices, faces)
    w = _GlbWriter()
    primitive = _base_primitive(w, vertices, normals0, faces, uv, patch, n_patches)

    ok = np.flatnonzero(patch_ok)
    targets = []
    for k in range(n_frames):
        positions = np.ascontiguousarray(grid[k, ok].reshape(-1, 3), dtype=np.float32)
        target = {"POSITION": w.accessor(positions - vertices, minmax=True)}
        if morph_normals:
            target["NORMAL"] = w.accessor(vertex_normals(positions, faces) - normals0)
        targets.append(target)
    primitive["targets"] = targets

    keys = n_frames + 1 if interpolation == "STEP" else n_frames
    times = (np.arange(keys, dtype=np.float64) / fps).astype(np.float32)
    weights = np.zeros((keys, n_frames), np.float32)
    weights[np.arange(keys), np.minimum(np.arange(keys), n_frames - 1)] = 1.0
    sampler = {"input": w.accessor(times, target=None, minmax=True),
               "output": w.accessor(weights.ravel(), target=None),
               "interpolation": interpolation}

    names = [f"frame_{k:03d}" for k in range(n_frames)]
    doc = _document(w, primitive, n_patches, res, patch_ok,
                    {"targetNames": names,
                     "tcsr": {"frames": n_frames, "fps": fps, "interpolation": interpolation}},
                    "tcsr_animation")
    initial = [0.0] * n_frames
    initial[0] = 1.0
    doc["meshes"][0]["weights"] = initial
    doc["animations"] = [{"name": "frames", "samplers": [sampler],
                          "channels": [{"sampler": 0,
                                        "target": {"node": 0, "path": "weights"}}]}]
    return w.glb(doc)
