"""Loading a sequence from whatever the user has: a folder or zip of per-frame
files, a single NPZ / NPY, a mesh sequence with ground truth, or uploaded files.

Everything ends in `LoadedSequence`: validated float32 (N_k, 3) frames, the
frame names, optional ground truth, and notes on what was done to the data.
"""

from __future__ import annotations

import io
import re
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from solver.cleaning import CleaningOptions, clean_frames
from solver.contracts import SEQUENCE_FORMATS
from solver.sequence.archive import checked_members, is_ignored, iter_members, open_zip
from solver.sequence.formats import (
    FRAME_FORMATS,
    RawFrame,
    Source,
    frame_format,
    load_npy_array,
    read_frame,
)
from solver.sequence.meshes import check_mesh, sample_mesh_sequence, sample_surface
from solver.sequence.validate import (
    SequenceError,
    SequenceLimits,
    check_total_points,
    validate_frames,
)

MESH_MODES = ("surface", "vertices")


@dataclass
class LoadOptions:
    """How to turn files into point clouds (the defaults suit the method)."""

    mesh_points: str = "surface"
    """For mesh frames: 'surface' (area-uniform samples) or 'vertices'."""
    surface_points: int | None = None
    """Samples per mesh frame; None: SequenceLimits.working_points."""
    seed: int = 0
    """Seeds surface sampling and subsampling."""
    subsample: bool = True
    """Subsample frames above SequenceLimits.working_points (reported in notes)."""
    drop_nonfinite: bool = False
    """Drop NaN / infinite points (organised depth-sensor clouds) instead of failing."""
    ignore_unknown: bool = False
    """Skip files of unsupported types in a folder or zip instead of failing."""
    cleaning: CleaningOptions = field(default_factory=CleaningOptions)

    def __post_init__(self) -> None:
        if self.mesh_points not in MESH_MODES:
            raise ValueError(f"mesh_points must be one of {MESH_MODES}, got {self.mesh_points!r}")
        if self.surface_points is not None and self.surface_points < 1:
            raise ValueError("surface_points must be positive")


@dataclass
class LoadedSequence:
    """A loaded, validated sequence.

    frames: T float32 arrays (N_k, 3) in the user's coordinates. names: T frame
    names (file names, archive member paths or NPZ keys). gt_vertices (T, V, 3)
    float32 and gt_faces (F, 3) int64: the ground-truth mesh sequence when the
    input was one (shared vertex order), else None. notes: what was done
    (sampling, subsampling, cleaning, skipped files).
    """

    frames: list[np.ndarray]
    names: list[str]
    source: str
    format: str
    notes: list[str] = field(default_factory=list)
    gt_vertices: np.ndarray | None = None
    gt_faces: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def has_ground_truth(self) -> bool:
        return self.gt_vertices is not None


_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> tuple:
    """Sort key putting frame2 before frame10 (digit runs compare as numbers)."""
    return tuple(
        (0, int(p), "") if p.isdigit() else (1, 0, p.lower()) for p in _DIGITS.split(name) if p
    )


def natural_sorted(names: Sequence[str]) -> list[str]:
    """Names in natural order (case-insensitive, numbers by value, ties by the raw name)."""
    return sorted(names, key=lambda n: (natural_key(n), n))


# ----------------------------------------------------------------------------- pipeline


def _finish(
    points: list[np.ndarray],
    names: list[str],
    source: str,
    fmt: str,
    limits: SequenceLimits,
    options: LoadOptions,
    notes: list[str],
    gt_vertices: np.ndarray | None = None,
    gt_faces: np.ndarray | None = None,
) -> LoadedSequence:
    """Validate, crop, subsample, clean, re-validate: the common tail of every loader.

    The crop box (cheap, may remove most of a raw capture) runs before subsampling
    to the working size; the neighbourhood-based steps run after it.
    """
    if options.drop_nonfinite:
        dropped = 0
        for k, p in enumerate(points):
            p = np.asarray(p)
            if p.ndim == 2 and np.issubdtype(p.dtype, np.floating):
                ok = np.isfinite(p).all(axis=1)
                dropped += int((~ok).sum())
                points[k] = p[ok]
        if dropped:
            notes.append(f"dropped {dropped} points with NaN or infinite coordinates")
    frames = validate_frames(points, limits, source, names)
    cleaning = options.cleaning
    if cleaning.crop_box is not None:
        crop = CleaningOptions(crop_box=cleaning.crop_box)
        frames, cnotes = clean_frames(frames, crop, names)
        notes.extend(cnotes)
        cleaning = replace(cleaning, crop_box=None)
    if options.subsample:
        rng = np.random.default_rng(options.seed)
        big = [k for k, f in enumerate(frames) if len(f) > limits.working_points]
        for k in big:
            idx = np.sort(rng.choice(len(frames[k]), limits.working_points, replace=False))
            frames[k] = frames[k][idx]
        if big:
            notes.append(
                f"subsampled {len(big)} of {len(frames)} frames with more than "
                f"{limits.working_points} points to {limits.working_points} (random, seed "
                f"{options.seed})"
            )
    if cleaning.any:
        frames, cnotes = clean_frames(frames, cleaning, names)
        notes.extend(cnotes)
    if options.cleaning.any:
        frames = validate_frames(frames, limits, f"{source} (after cleaning)", names)
    return LoadedSequence(frames, names, source, fmt, notes, gt_vertices, gt_faces)


def _from_raw(
    raw: list[tuple[str, RawFrame]],
    source: str,
    fmt: str,
    limits: SequenceLimits,
    options: LoadOptions,
    notes: list[str],
) -> LoadedSequence:
    """Per-frame files read -> points (mesh vertices or surface samples) -> _finish."""
    names = [n for n, _ in raw]
    meshes = [r for _, r in raw if r.faces is not None]
    gt_v = gt_f = None
    if meshes and len(meshes) == len(raw):
        f0, v0 = raw[0][1].faces, len(raw[0][1].vertices)
        if all(len(r.vertices) == v0 and np.array_equal(r.faces, f0) for _, r in raw):
            gt_v = np.stack([r.vertices for _, r in raw]).astype(np.float32)
            gt_f = np.asarray(f0, dtype=np.int64)
            notes.append("all frames are meshes with one vertex order: kept as ground truth")
    points: list[np.ndarray] = []
    if meshes and options.mesh_points == "surface":
        n = options.surface_points or limits.working_points
        rng = np.random.default_rng(options.seed)
        for name, r in raw:
            if r.faces is None:
                points.append(r.vertices)
            else:
                points.append(
                    sample_surface(r.vertices, r.faces, n, rng, where=f"{source}: {name}")
                )
        notes.append(
            f"sampled {n} area-uniform surface points from each of {len(meshes)} mesh frames"
        )
    else:
        points = [r.vertices for _, r in raw]
        if meshes:
            notes.append(f"used the vertices of {len(meshes)} mesh frames")
    return _finish(points, names, source, fmt, limits, options, notes, gt_v, gt_f)


def _frame_entries(
    entries: list[tuple[str, object]],
    source: str,
    limits: SequenceLimits,
    options: LoadOptions,
    notes: list[str],
) -> tuple[list[tuple[str, object]], str]:
    """Filter per-frame entries (name, payload): drop hidden files, check types, sort."""
    entries = [(n, s) for n, s in entries if not is_ignored(n)]
    unknown = [n for n, _ in entries if frame_format(n) is None]
    if unknown:
        if not options.ignore_unknown:
            shown = ", ".join(natural_sorted(unknown)[:5]) + (" ..." if len(unknown) > 5 else "")
            raise SequenceError(
                f"{source}: unsupported file type(s): {shown}; supported per-frame types: "
                f"{', '.join(sorted(FRAME_FORMATS))}"
            )
        notes.append(f"ignored {len(unknown)} file(s) of unsupported types")
        entries = [(n, s) for n, s in entries if frame_format(n) is not None]
    if not entries:
        raise SequenceError(
            f"{source}: no frame files found (supported: {', '.join(sorted(FRAME_FORMATS))})"
        )
    kinds = {frame_format(n) for n, _ in entries} - {None}
    if kinds == {"las", "laz"}:
        kinds = {"las"}
    if len(kinds) > 1:
        by = {k: next(n for n, _ in entries if frame_format(n) == k) for k in sorted(kinds)}
        listed = ", ".join(f"{k}: {n}" for k, n in by.items())
        raise SequenceError(
            f"{source}: frame files of mixed formats ({listed}); use one format for all frames"
        )
    dup = {n for n, _ in entries if sum(1 for m, _ in entries if m == n) > 1}
    if dup:
        raise SequenceError(f"{source}: duplicate frame names: {sorted(dup)[:5]}")
    if len(entries) > limits.max_frames:
        raise SequenceError(
            f"{source}: too many frames ({len(entries)}; at most {limits.max_frames} are allowed)"
        )
    order = {n: i for i, n in enumerate(natural_sorted([n for n, _ in entries]))}
    entries.sort(key=lambda e: order[e[0]])
    return entries, kinds.pop()


def _check_size(name: str, src: Source, limits: SequenceLimits) -> None:
    size = len(src) if isinstance(src, bytes | bytearray) else Path(src).stat().st_size
    if size > limits.max_file_bytes:
        raise SequenceError(
            f"{name}: file of {size} bytes; at most {limits.max_file_bytes} are allowed"
        )


def _read_entries(
    entries: list[tuple[str, object]], limits: SequenceLimits, source: str = "input"
) -> list[tuple[str, RawFrame]]:
    """Read every frame file; stops at the frame whose points pass max_total_points."""
    raw = []
    total = 0
    for name, src in entries:
        _check_size(name, src, limits)  # type: ignore[arg-type]
        frame = read_frame(name, src)  # type: ignore[arg-type]
        total += len(frame.vertices)
        check_total_points(total, len(raw), limits, source, [n for n, _ in entries])
        raw.append((name, frame))
    return raw


def load_folder(path: Path, limits: SequenceLimits, options: LoadOptions) -> LoadedSequence:
    """A folder of per-frame files (subfolders included, symbolic links refused)."""
    source = str(path)
    notes: list[str] = []
    entries: list[tuple[str, object]] = []
    for p in path.rglob("*"):
        rel = p.relative_to(path).as_posix()
        if is_ignored(rel):
            continue
        if p.is_symlink():
            raise SequenceError(f"{source}: {rel} is a symbolic link; refused")
        if p.is_file():
            entries.append((rel, p))
    entries, fmt = _frame_entries(entries, source, limits, options, notes)
    return _from_raw(_read_entries(entries, limits, source), source, fmt, limits, options, notes)


def load_zip(
    src: Source, limits: SequenceLimits, options: LoadOptions, source: str = "archive"
) -> LoadedSequence:
    """A zip of per-frame files, read in memory with the checks of solver.sequence.archive."""
    notes: list[str] = []
    fileobj = io.BytesIO(src) if isinstance(src, bytes | bytearray) else src
    with open_zip(fileobj, source) as zf:
        members = checked_members(zf, limits, source)
        entries, fmt = _frame_entries([(n, i) for n, i in members], source, limits, options, notes)
        wanted = {n for n, _ in entries}
        parsed = {}  # decompress and parse one member at a time; only the points are kept
        total = 0
        for rel, data in iter_members(zf, limits, source):
            if rel in wanted:
                parsed[rel] = read_frame(rel, data)
                total += len(parsed[rel].vertices)
                check_total_points(total, len(parsed) - 1, limits, source, list(parsed))
    raw = [(n, parsed[n]) for n, _ in entries]
    return _from_raw(raw, source, f"zip/{fmt}", limits, options, notes)


def _npz_frames(name: str, d: np.lib.npyio.NpzFile) -> tuple[list[np.ndarray], list[str]]:
    keys = list(d.files)

    def get(key: str) -> np.ndarray:
        try:
            return d[key]
        except ValueError as exc:
            if "pickle" in str(exc).lower():
                raise SequenceError(
                    f"{name}: array {key!r} holds Python objects (pickled); store frames of "
                    "different sizes as separate keys points_0, points_1, ... instead"
                ) from exc
            raise SequenceError(f"{name}: array {key!r} is unreadable ({exc})") from exc

    if "points" in keys:
        arr = get("points")
        if arr.ndim != 3:
            raise SequenceError(f"{name}: 'points' must have shape (T, N, 3), got {arr.shape}")
        return list(arr), [f"points[{k}]" for k in range(len(arr))]
    frame_keys = [k for k in keys if re.fullmatch(r"points_\d+", k)] or keys
    if not frame_keys:
        raise SequenceError(f"{name}: empty NPZ (no arrays)")
    frame_keys = natural_sorted(frame_keys)
    return [get(k) for k in frame_keys], frame_keys


def load_npz(
    name: str, src: Source, limits: SequenceLimits, options: LoadOptions
) -> LoadedSequence:
    """Single NPZ: a mesh sequence with ground truth (`vertices` (T, V, 3) + `faces`
    (F, 3), optional `frame_names`), or `points` (T, N, 3), or per-frame arrays
    (keys `points_0`, `points_1`, ... or any keys, in natural order)."""
    fileobj = io.BytesIO(src) if isinstance(src, bytes | bytearray) else open(src, "rb")  # noqa: SIM115
    notes: list[str] = []
    with fileobj:
        with open_zip(fileobj, name) as zf:  # an NPZ is a zip: same caps before reading
            checked_members(zf, limits, name)
        fileobj.seek(0)
        try:
            d = np.load(fileobj, allow_pickle=False)
        except (ValueError, OSError, zipfile.BadZipFile) as exc:
            raise SequenceError(f"{name}: not a readable NPZ file ({exc})") from exc
        if not isinstance(d, np.lib.npyio.NpzFile):
            raise SequenceError(f"{name}: not an NPZ archive")
        with d:
            if "vertices" in d.files and "faces" in d.files:
                return _mesh_sequence(name, d, limits, options, notes)
            frames, names = _npz_frames(name, d)
    if len(frames) > limits.max_frames:
        raise SequenceError(
            f"{name}: too many frames ({len(frames)}; at most {limits.max_frames} are allowed)"
        )
    return _finish(frames, names, name, "npz", limits, options, notes)


def _mesh_sequence(
    name: str,
    d: np.lib.npyio.NpzFile,
    limits: SequenceLimits,
    options: LoadOptions,
    notes: list[str],
) -> LoadedSequence:
    vertices = np.asarray(d["vertices"])
    faces = np.asarray(d["faces"])
    if vertices.ndim != 3 or vertices.shape[2] != 3:
        raise SequenceError(f"{name}: 'vertices' must have shape (T, V, 3), got {vertices.shape}")
    if not np.isfinite(vertices).all():
        raise SequenceError(f"{name}: 'vertices' has NaN or infinite values")
    check_mesh(vertices[0], faces, where=name)
    t = len(vertices)
    if t > limits.max_frames:
        raise SequenceError(
            f"{name}: too many frames ({t}; at most {limits.max_frames} are allowed)"
        )
    if "frame_names" in d.files:
        names = [str(s) for s in np.asarray(d["frame_names"]).reshape(-1)]
        if len(names) != t:
            raise SequenceError(f"{name}: {len(names)} frame_names for {t} frames")
    else:
        names = [f"frame {k}" for k in range(t)]
    if options.mesh_points == "surface":
        n = options.surface_points or limits.working_points
        frames = sample_mesh_sequence(vertices, faces, n, seed=options.seed)
        notes.append(
            f"sampled {n} area-uniform surface points per frame from the mesh sequence "
            f"(seed {options.seed}); ground truth kept"
        )
    else:
        frames = list(vertices)
        notes.append("used the mesh vertices as points; ground truth kept")
    return _finish(
        frames,
        names,
        name,
        "mesh-npz",
        limits,
        options,
        notes,
        vertices.astype(np.float32),
        faces.astype(np.int64),
    )


def load_npy_sequence(
    name: str, src: Source, limits: SequenceLimits, options: LoadOptions
) -> LoadedSequence:
    """Single NPY holding (T, N, 3)."""
    arr = load_npy_array(name, src)
    if arr.ndim != 3:
        raise SequenceError(
            f"{name}: a sequence NPY must have shape (T, N, 3), got {arr.shape}"
            + ("; an (N, 3) array is a single frame" if arr.ndim == 2 else "")
        )
    names = [f"{Path(name).name}[{k}]" for k in range(len(arr))]
    return _finish(list(arr), names, name, "npy", limits, options, [])


# ----------------------------------------------------------------------------- entry points


def load_sequence(
    path: str | Path, limits: SequenceLimits | None = None, options: LoadOptions | None = None
) -> LoadedSequence:
    """Load a sequence from a folder, a zip, an NPZ, an NPY (T, N, 3) or a mesh-sequence NPZ.

    Raises SequenceError (naming the file or frame) for anything unusable.
    """
    limits = limits or SequenceLimits()
    options = options or LoadOptions()
    path = Path(path)
    if not path.exists():
        raise SequenceError(f"{path}: no such file or folder")
    if path.is_dir():
        return load_folder(path, limits, options)
    return load_sequence_from_files([(path.name, path)], limits, options, source=str(path))


def load_sequence_from_files(
    files: Sequence[tuple[str, bytes | str | Path]],
    limits: SequenceLimits | None = None,
    options: LoadOptions | None = None,
    source: str = "upload",
) -> LoadedSequence:
    """Load from uploaded files: one zip / NPZ / NPY (T, N, 3) on its own, or several
    per-frame files (name, bytes or path), sorted naturally by name.

    Names are used for their extension, order and messages only (never as paths).
    """
    limits = limits or SequenceLimits()
    options = options or LoadOptions()
    if not files:
        raise SequenceError(f"{source}: no files")
    norm: list[tuple[str, Source]] = []
    for name, src in files:
        if not isinstance(src, bytes | bytearray):
            src = Path(src)
        norm.append((str(name).replace("\\", "/").split("/")[-1] or "unnamed", src))
    if len(norm) == 1:
        name, src = norm[0]
        kind = SEQUENCE_FORMATS.get(Path(name).suffix.lower())
        if kind is not None:
            if kind != "zip":  # a zip's members are checked one by one instead
                _check_size(name, src, limits)
            label = source if source != "upload" else name
            if kind == "zip":
                if not isinstance(src, bytes | bytearray):
                    with open(src, "rb") as f:
                        return load_zip(f, limits, options, label)  # type: ignore[arg-type]
                return load_zip(src, limits, options, label)
            if kind == "npz":
                return load_npz(label, src, limits, options)
            return load_npy_sequence(label, src, limits, options)
    else:
        seq = [n for n, _ in norm if Path(n).suffix.lower() in (".zip", ".npz")]
        if seq:
            raise SequenceError(f"{source}: {seq[0]} holds a whole sequence; upload it on its own")
    notes: list[str] = []
    entries, fmt = _frame_entries(list(norm), source, limits, options, notes)
    return _from_raw(_read_entries(entries, limits, source), source, fmt, limits, options, notes)
