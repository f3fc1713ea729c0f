"""Synthetic deforming-mesh sequences with ground-truth correspondences (numpy, trimesh).

Every sample is a mesh whose vertex order is the same in all frames (so vertex
i of frame a corresponds to vertex i of frame b) plus point clouds sampled
area-uniformly and independently per frame. Units: the shapes are about 1 unit
across; y is up.

- walker: a four-legged animal (body, neck, head, tail, two-segment legs; rigid
  capsules on a skeleton) trotting forward; it has a front and a back, so it is
  not rotationally symmetric.
- cylinder: a capped tube bending sideways and twisting about its axis.
- sheet: a rectangular open surface waving like a flag pinned on one edge.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from solver.sequence.formats import write_frame
from solver.sequence.meshes import sample_mesh_sequence


@dataclass
class SampleSequence:
    """A sample: frames T x (N, 3) float32, gt_vertices (T, V, 3) float32, faces (F, 3) int64."""

    name: str
    frames: list[np.ndarray]
    gt_vertices: np.ndarray
    faces: np.ndarray

    @property
    def frame_names(self) -> list[str]:
        return [f"frame_{k + 1}" for k in range(len(self.frames))]


def _rot(axis: str, angle: float) -> np.ndarray:
    """3x3 rotation by angle (radians) about the x, y or z axis."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _grid_faces(rows: int, cols: int, wrap: bool = False) -> np.ndarray:
    """Triangles (F, 3) of a rows x cols vertex grid (index r * cols + c); wrap joins columns."""
    faces = []
    cmax = cols if wrap else cols - 1
    for r in range(rows - 1):
        for c in range(cmax):
            a, b = r * cols + c, r * cols + (c + 1) % cols
            d, e = a + cols, b + cols
            faces += [(a, b, e), (a, e, d)]
    return np.asarray(faces, dtype=np.int64)


# ----------------------------------------------------------------------------- walker


@dataclass
class _Part:
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float
    chain: list[str]  # joint names from the root outwards


_HIP_Y, _KNEE_Y, _FOOT_Y = 0.52, 0.29, 0.05
_LEGS = {"fl": (0.34, 0.13), "fr": (0.34, -0.13), "bl": (-0.34, 0.13), "br": (-0.34, -0.13)}
_JOINTS: dict[str, tuple[float, float, float]] = {
    "neck": (0.42, 0.68, 0.0),
    "tail": (-0.52, 0.68, 0.0),
    **{f"hip_{k}": (x, _HIP_Y, z) for k, (x, z) in _LEGS.items()},
    **{f"knee_{k}": (x, _KNEE_Y, z) for k, (x, z) in _LEGS.items()},
}
_PARTS: list[_Part] = [
    _Part((-0.45, 0.62, 0.0), (0.45, 0.62, 0.0), 0.2, []),
    _Part((0.42, 0.68, 0.0), (0.68, 0.92, 0.0), 0.085, ["neck"]),
    _Part((0.68, 0.95, 0.0), (0.95, 0.86, 0.0), 0.115, ["neck"]),
    _Part((0.92, 1.02, 0.05), (0.9, 1.1, 0.07), 0.035, ["neck"]),  # one ear: breaks symmetry
    _Part((-0.52, 0.68, 0.0), (-0.95, 0.86, 0.0), 0.045, ["tail"]),
] + [
    p
    for k, (x, z) in _LEGS.items()
    for p in (
        _Part((x, _HIP_Y, z), (x, _KNEE_Y, z), 0.065, [f"hip_{k}"]),
        _Part((x, _KNEE_Y, z), (x, _FOOT_Y, z), 0.05, [f"hip_{k}", f"knee_{k}"]),
    )
]


def _capsule(start: np.ndarray, end: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A capsule mesh between two points: vertices (V, 3), faces (F, 3)."""
    import trimesh

    d = end - start
    length = float(np.linalg.norm(d))
    count = [10, 14] if radius < 0.1 else [16, 24]
    mesh = trimesh.creation.capsule(height=length, radius=radius, count=count)
    align = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], d / length)[:3, :3]
    v = np.asarray(mesh.vertices) @ align.T + (start + end) / 2
    return v, np.asarray(mesh.faces, dtype=np.int64)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _walker_rest() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest mesh: vertices (V, 3), faces (F, 3), part index per vertex (V,).

    Faces hidden inside another part are dropped so samples lie on the outer skin.
    """
    verts, faces, part_of = [], [], []
    offset = 0
    for i, part in enumerate(_PARTS):
        v, f = _capsule(np.array(part.start), np.array(part.end), part.radius)
        centroids = v[f].mean(axis=1)
        inside = np.zeros(len(f), dtype=bool)
        for j, other in enumerate(_PARTS):
            if j != i:
                dist = _segment_distance(centroids, np.array(other.start), np.array(other.end))
                inside |= dist < other.radius * 0.97
        verts.append(v)
        faces.append(f[~inside] + offset)
        part_of.append(np.full(len(v), i))
        offset += len(v)
    v, f, p = np.concatenate(verts), np.concatenate(faces), np.concatenate(part_of)
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f], p[used]


def _walker_pose(phase: float, travel: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Joint name -> (rotation 3x3, pivot) at gait phase (radians); '' is the root."""
    pose: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    bob = 0.015 * np.sin(2 * phase)
    pose[""] = (_rot("z", 0.03 * np.sin(2 * phase)), np.array([travel, bob, 0.0]))
    pose["neck"] = (_rot("z", 0.15 * np.sin(phase)), np.array(_JOINTS["neck"]))
    pose["tail"] = (_rot("y", 0.5 * np.sin(phase)) @ _rot("z", 0.2), np.array(_JOINTS["tail"]))
    offsets = {"fl": 0.0, "br": 0.0, "fr": np.pi, "bl": np.pi}  # trot: diagonal pairs
    for leg, off in offsets.items():
        swing = 0.45 * np.sin(phase + off)
        lift = max(0.0, np.sin(phase + off + np.pi / 2))
        bend = (-0.7 if leg.startswith("f") else 0.7) * lift
        pose[f"hip_{leg}"] = (_rot("z", swing), np.array(_JOINTS[f"hip_{leg}"]))
        pose[f"knee_{leg}"] = (_rot("z", bend), np.array(_JOINTS[f"knee_{leg}"]))
    return pose


def _walker(n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    rest, faces, part_of = _walker_rest()
    out = np.empty((n_frames, len(rest), 3))
    for t in range(n_frames):
        phase = 2 * np.pi * t / max(n_frames, 1) * max(1, n_frames // 12)
        pose = _walker_pose(phase, travel=0.35 * t / max(n_frames - 1, 1))
        v = rest.copy()
        for i, part in enumerate(_PARTS):
            sel = part_of == i
            x = v[sel]
            for joint in reversed(part.chain):  # innermost joint first, in rest coordinates
                r, pivot = pose[joint]
                x = (x - pivot) @ r.T + pivot
            v[sel] = x
        r, trans = pose[""]
        centre = np.array([0.0, 0.62, 0.0])
        out[t] = (v - centre) @ r.T + centre + trans
    return out, faces


# ----------------------------------------------------------------------------- cylinder, sheet


def _cylinder(n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    rows, cols, radius, height = 33, 24, 0.22, 1.6
    ang = 2 * np.pi * np.arange(cols) / cols
    y = np.linspace(-height / 2, height / 2, rows)
    side = np.stack(
        [
            np.tile(radius * np.cos(ang), rows),
            np.repeat(y, cols),
            np.tile(radius * np.sin(ang), rows),
        ],
        axis=1,
    )
    bottom, top = len(side), len(side) + 1
    rest = np.concatenate([side, [[0.0, -height / 2, 0.0], [0.0, height / 2, 0.0]]])
    faces = [_grid_faces(rows, cols, wrap=True)]
    faces.append(np.array([(bottom, (c + 1) % cols, c) for c in range(cols)]))
    last = (rows - 1) * cols
    faces.append(np.array([(top, last + c, last + (c + 1) % cols) for c in range(cols)]))
    faces_all = np.concatenate(faces).astype(np.int64)
    out = np.empty((n_frames, len(rest), 3))
    for t in range(n_frames):
        s = np.sin(2 * np.pi * t / max(n_frames, 1))
        twist = 0.5 * np.pi * s * (rest[:, 1] + height / 2) / height
        c, sn = np.cos(twist), np.sin(twist)
        x = c * rest[:, 0] - sn * rest[:, 2]
        z = sn * rest[:, 0] + c * rest[:, 2]
        yy = rest[:, 1] + height / 2  # bend from the bottom end, which stays put
        kappa = 1.4 * np.sin(np.pi * t / max(n_frames - 1, 1)) + 1e-9
        rc = 1.0 / kappa
        theta = yy * kappa
        out[t, :, 0] = rc - (rc - x) * np.cos(theta)
        out[t, :, 1] = (rc - x) * np.sin(theta) - height / 2
        out[t, :, 2] = z
    return out, faces_all


def _sheet(n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = 21, 31
    x, z = np.meshgrid(np.linspace(-0.6, 0.6, cols), np.linspace(-0.4, 0.4, rows))
    x, z = x.ravel(), z.ravel()
    faces = _grid_faces(rows, cols)
    out = np.empty((n_frames, len(x), 3))
    for t in range(n_frames):
        w = 2 * np.pi * t / max(n_frames, 1)
        amp = (x + 0.6) / 1.2  # pinned at x = -0.6
        y = 0.18 * amp * np.sin(2 * np.pi * x / 0.8 - w) + 0.05 * amp * np.sin(np.pi * z / 0.8 + w)
        xs = x - 0.05 * amp**2 * (1 - np.cos(w))  # the free edge pulls in a little as it waves
        out[t] = np.stack([xs, y, z], axis=1)
    return out, faces


_BUILDERS: dict[str, Callable[[int], tuple[np.ndarray, np.ndarray]]] = {
    "walker": _walker,
    "cylinder": _cylinder,
    "sheet": _sheet,
}
SAMPLES: tuple[str, ...] = tuple(_BUILDERS)
"""Names accepted by make_sample."""
DESCRIPTIONS: dict[str, str] = {
    "walker": "a four-legged animal trotting forward (articulated capsules on a skeleton)",
    "cylinder": "a capped tube bending sideways and twisting about its axis",
    "sheet": "a rectangular open surface waving like a flag pinned on one edge",
}
"""Sample name -> one-line description (for the CLI and the service's sample list)."""


def make_sample(
    name: str,
    n_frames: int = 12,
    n_points: int = 2000,
    rotate: bool = False,
    noise: float = 0.0,
    seed: int = 0,
) -> SampleSequence:
    """Build sample `name` with n_frames frames of n_points points each.

    rotate: turn the whole shape gradually about the vertical (y) axis, from 0
    in the first frame to 180 degrees in the last. noise: Gaussian noise on the
    points (not on the ground truth) with sigma = noise x the first frame's
    largest bounding-box side.
    """
    if name not in _BUILDERS:
        raise ValueError(f"unknown sample {name!r}; choose one of {', '.join(SAMPLES)}")
    if n_frames < 2:
        raise ValueError(f"n_frames must be at least 2, got {n_frames}")
    if n_points < 1:
        raise ValueError(f"n_points must be positive, got {n_points}")
    if noise < 0:
        raise ValueError(f"noise must be >= 0, got {noise}")
    vertices, faces = _BUILDERS[name](n_frames)
    if rotate:
        for t in range(n_frames):
            vertices[t] = vertices[t] @ _rot("y", np.pi * t / (n_frames - 1)).T
    vertices = vertices.astype(np.float32)
    frames = sample_mesh_sequence(vertices, faces, n_points, seed=seed)
    if noise > 0:
        scale = float((vertices[0].max(axis=0) - vertices[0].min(axis=0)).max())
        rng = np.random.default_rng(seed + 1)
        frames = [(f + rng.normal(0.0, noise * scale, f.shape)).astype(np.float32) for f in frames]
    return SampleSequence(name, frames, vertices, faces.astype(np.int64))


def write_sample(sample: SampleSequence, outdir: str | Path) -> dict[str, Path]:
    """Write a sample in every supported format; returns format label -> path written.

    Folders of per-frame point clouds (ply, ply_ascii, obj, xyz, npy, pcd, las,
    laz), folders of per-frame GT meshes (mesh_ply, mesh_obj), a zip of the ply
    folder, `points.npz` (points (T, N, 3)), `points.npy` (T, N, 3), and
    `<name>.npz` with the ground truth in the layout of ../shared/data
    (vertices (T, V, 3), faces (F, 3) int32, frame_names (T,)).
    """
    import laspy

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    names = sample.frame_names
    written: dict[str, Path] = {}
    folders = {
        "ply": ".ply",
        "ply_ascii": ".ply",
        "obj": ".obj",
        "xyz": ".xyz",
        "npy": ".npy",
        "pcd": ".pcd",
        "las": ".las",
    }
    if laspy.LazBackend.detect_available():
        folders["laz"] = ".laz"
    for label, ext in folders.items():
        d = out / label
        d.mkdir(exist_ok=True)
        for name, pts in zip(names, sample.frames, strict=True):
            write_frame(d / f"{name}{ext}", pts, binary=label != "ply_ascii")
        written[label] = d
    for label, ext in (("mesh_ply", ".ply"), ("mesh_obj", ".obj")):
        d = out / label
        d.mkdir(exist_ok=True)
        for name, v in zip(names, sample.gt_vertices, strict=True):
            write_frame(d / f"{name}{ext}", v, faces=sample.faces)
        written[label] = d
    zpath = out / "ply.zip"
    with zipfile.ZipFile(zpath, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in names:
            zf.write(out / "ply" / f"{name}.ply", f"{sample.name}/{name}.ply")
    written["zip"] = zpath
    stacked = np.stack(sample.frames) if len({len(f) for f in sample.frames}) == 1 else None
    if stacked is not None:
        np.savez_compressed(out / "points.npz", points=stacked)
        np.save(out / "points.npy", stacked)
        written["npz"] = out / "points.npz"
        written["npy_sequence"] = out / "points.npy"
    gt = out / f"{sample.name}.npz"
    np.savez_compressed(
        gt,
        vertices=sample.gt_vertices.astype(np.float32),
        faces=sample.faces.astype(np.int32),
        frame_names=np.array([f"{n}.obj" for n in names]),
    )
    written["ground_truth"] = gt
    return written


def write_sample_library(folder: str | Path) -> list[Path]:
    """Each sample's ground truth as folder/NAME.npz (vertices (T, V, 3), faces (F, 3)),
    written once: an existing folder is left as it is. Returns the NPZ files there."""
    from solver.files import atomic_write

    folder = Path(folder)
    if folder.is_dir():
        return sorted(folder.glob("*.npz"))
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name in SAMPLES:
        s = make_sample(name)
        path = folder / f"{name}.npz"
        atomic_write(path, lambda tmp, s=s: np.savez(tmp, vertices=s.gt_vertices, faces=s.faces))
        out.append(path)
    return out
