"""Readers and writers of single-frame files: PLY, OBJ, XYZ/TXT, NPY, PCD, LAS/LAZ.

A reader takes a file name (for its extension and error messages) and either the
file's bytes or a path, and returns a `RawFrame`: vertices (N, 3) float64 and,
for meshes, faces (F, 3) int64. Whether a mesh contributes its vertices or
area-uniform surface samples is decided by the loader (solver.sequence.load).
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from solver.contracts import FRAME_FORMATS
from solver.sequence.validate import SequenceError

Source = bytes | Path


@dataclass
class RawFrame:
    """One frame as read: vertices (N, 3) float64 and faces (F, 3) int64 or None."""

    vertices: np.ndarray
    faces: np.ndarray | None = None


def frame_format(name: str) -> str | None:
    """The frame format of a file name by its extension (case-insensitive), or None."""
    return FRAME_FORMATS.get(Path(name).suffix.lower())


def _as_file(src: Source) -> io.BufferedIOBase:
    return io.BytesIO(src) if isinstance(src, bytes | bytearray) else open(src, "rb")


def _xyz_columns(arr: np.ndarray, name: str) -> np.ndarray:
    if arr.ndim == 1 and arr.size >= 3:  # a single line
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise SequenceError(f"{name}: expected at least 3 columns (x y z), got shape {arr.shape}")
    return arr[:, :3]


def _triangulate(polys: object, name: str) -> np.ndarray:
    """Faces as polygons (an (F, k) array, or a sequence of index arrays of any
    lengths, as plyfile gives) -> fan triangles (F', 3) int64, in the polygons'
    order. Vectorised by polygon size: no Python object per triangle."""
    arr = polys if isinstance(polys, np.ndarray) else None
    if arr is not None and arr.dtype != object and arr.ndim == 2:
        lengths = np.full(len(arr), arr.shape[1], dtype=np.int64)
        flat = arr.reshape(-1)
    else:
        items = list(polys) if not isinstance(polys, np.ndarray) else polys
        lengths = np.fromiter((len(p) for p in items), dtype=np.int64, count=len(items))
        flat = np.concatenate([np.asarray(p).reshape(-1) for p in items]) if len(items) else (
            np.zeros(0, dtype=np.int64))
    if len(lengths) and lengths.min() < 3:
        k = int(np.argmin(lengths))
        raise SequenceError(f"{name}: a face with {lengths[k]} vertices (needs at least 3)")
    if not np.issubdtype(flat.dtype, np.integer):
        raise SequenceError(f"{name}: face vertex indices must be integers, got {flat.dtype}")
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    first_tri = np.concatenate([[0], np.cumsum(lengths - 2)[:-1]]).astype(np.int64)
    tris = np.empty((int((lengths - 2).sum()), 3), dtype=np.int64)
    for size in np.unique(lengths):  # polygons of one size at a time
        sel = np.flatnonzero(lengths == size)
        corners = flat[starts[sel, None] + np.arange(size)]  # (n, size)
        for i in range(1, int(size) - 1):  # triangle i of each fan: (0, i, i + 1)
            tris[first_tri[sel] + i - 1] = corners[:, [0, i, i + 1]]
    return tris


def read_ply(name: str, src: Source) -> RawFrame:
    """PLY (ASCII or binary): the `vertex` element's x, y, z; faces if present."""
    from plyfile import PlyData, PlyElementParseError

    # Triangles first: a binary file on disk is then memory-mapped with its faces as
    # one (F, 3) array (plyfile checks every length); otherwise, or where a face is
    # not a triangle, plyfile's general reader (one small array a face).
    triangles = {"face": {"vertex_indices": 3, "vertex_index": 3}}
    ply = None
    for known in (triangles, {}):
        with _as_file(src) as f:
            try:
                ply = PlyData.read(f, known_list_len=known)
                break
            except PlyElementParseError as exc:
                if known and "unexpected list length" in str(exc):
                    continue
                raise SequenceError(f"{name}: not a readable PLY file ({exc})") from exc
            except Exception as exc:  # plyfile raises several types for malformed files
                raise SequenceError(f"{name}: not a readable PLY file ({exc})") from exc
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise SequenceError(f"{name}: PLY file has no 'vertex' element (has {names})")
    vert = ply["vertex"].data
    missing = [c for c in ("x", "y", "z") if c not in (vert.dtype.names or ())]
    if missing:
        raise SequenceError(f"{name}: PLY vertices lack the properties {missing}")
    vertices = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    faces = None
    if "face" in names and ply["face"].count > 0:
        fdata = ply["face"].data
        key = next((k for k in ("vertex_indices", "vertex_index") if k in fdata.dtype.names), None)
        if key is None:
            raise SequenceError(f"{name}: PLY faces lack 'vertex_indices'")
        faces = _triangulate(fdata[key], name)
    return RawFrame(vertices, faces)


def read_obj(name: str, src: Source) -> RawFrame:
    """Wavefront OBJ through trimesh (process=False, vertex order kept)."""
    import trimesh

    with _as_file(src) as f:
        try:
            loaded = trimesh.load(f, file_type="obj", process=False, maintain_order=True)
        except Exception as exc:
            raise SequenceError(f"{name}: not a readable OBJ file ({exc})") from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = list(loaded.geometry.values())
        if not geoms:
            raise SequenceError(f"{name}: OBJ file has no vertices")
        if all(isinstance(g, trimesh.Trimesh) for g in geoms):
            loaded = trimesh.util.concatenate(geoms)
        else:
            return RawFrame(np.concatenate([np.asarray(g.vertices) for g in geoms]))
    vertices = np.asarray(loaded.vertices, dtype=np.float64).reshape(-1, 3)
    faces = getattr(loaded, "faces", None)
    if faces is not None and len(faces) == 0:
        faces = None
    return RawFrame(vertices, None if faces is None else np.asarray(faces, dtype=np.int64))


def read_xyz(name: str, src: Source) -> RawFrame:
    """Text, one point a line: x y z [more columns ignored]; '#' comments; commas allowed.

    Parsed by numpy's C reader from the bytes (commas made spaces in one pass):
    memory of the order of the file and the points, never a Python object a line.
    """
    raw = src if isinstance(src, bytes | bytearray) else Path(src).read_bytes()
    try:
        raw.decode("utf-8")  # a check only: numpy reads the bytes
    except UnicodeDecodeError as exc:
        raise SequenceError(f"{name}: not a text file (x y z per line)") from exc
    text = io.BytesIO(bytes(raw).replace(b",", b" "))
    try:
        with warnings.catch_warnings():  # an empty file: our own error below
            warnings.simplefilter("ignore", UserWarning)
            arr = np.loadtxt(text, dtype=np.float64, comments=["#", "//"], ndmin=2,
                             usecols=(0, 1, 2), encoding="utf-8")
    except ValueError as exc:
        if "column" in str(exc) and "index" in str(exc):
            raise SequenceError(f"{name}: expected at least 3 columns (x y z)") from exc
        raise SequenceError(f"{name}: not x y z numbers per line ({exc})") from exc
    if arr.size == 0:
        raise SequenceError(f"{name}: empty frame (no points)")
    return RawFrame(_xyz_columns(arr, name))


def read_npy(name: str, src: Source) -> RawFrame:
    """NumPy .npy holding an (N, 3) array (no pickles)."""
    arr = load_npy_array(name, src)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SequenceError(f"{name}: a frame NPY must have shape (N, 3), got {arr.shape}")
    return RawFrame(arr)


def load_npy_array(name: str, src: Source) -> np.ndarray:
    """Read an .npy array safely (allow_pickle=False)."""
    with _as_file(src) as f:
        try:
            return np.load(f, allow_pickle=False)
        except ValueError as exc:
            if "pickle" in str(exc).lower():
                raise SequenceError(
                    f"{name}: holds Python objects (pickled); only numeric arrays are accepted"
                ) from exc
            raise SequenceError(f"{name}: not a readable NPY file ({exc})") from exc
        except (OSError, EOFError) as exc:
            raise SequenceError(f"{name}: not a readable NPY file ({exc})") from exc


def read_pcd(name: str, src: Source) -> RawFrame:
    """Point Cloud Library .pcd (ASCII, binary, binary_compressed) through pypcd4."""
    from pypcd4 import PointCloud

    with _as_file(src) as f:
        try:
            pc = PointCloud.from_fileobj(f)  # type: ignore[arg-type]
        except Exception as exc:
            raise SequenceError(f"{name}: not a readable PCD file ({exc})") from exc
    missing = [c for c in ("x", "y", "z") if c not in pc.fields]
    if missing:
        raise SequenceError(f"{name}: PCD file lacks the fields {missing} (has {pc.fields})")
    return RawFrame(np.asarray(pc.numpy(("x", "y", "z")), dtype=np.float64).reshape(-1, 3))


def check_las_header(name: str, head: bytes, size: int, compressed: bool) -> None:
    """Sanity-check a LAS/LAZ public header against the file size before laspy parses it.

    A corrupt count of variable-length records makes laspy spin for minutes on a
    tiny file; refuse counts that cannot fit. head: the first 375 bytes (or the
    whole file), size: the file's length in bytes.
    """
    import struct

    if len(head) < 227 or head[:4] != b"LASF":
        raise SequenceError(f"{name}: not a readable LAS/LAZ file (no 'LASF' header)")
    header_size, offset_points, n_vlrs = struct.unpack_from("<HII", head, 94)
    record_length = struct.unpack_from("<H", head, 105)[0]
    n_points = struct.unpack_from("<I", head, 107)[0]
    minor = head[25]
    if not header_size <= offset_points <= size:
        raise SequenceError(f"{name}: corrupt LAS header (point data offset {offset_points} "
                            f"outside the file of {size} bytes)")
    if n_vlrs * 54 > offset_points - header_size:
        raise SequenceError(f"{name}: corrupt LAS header ({n_vlrs} variable-length records "
                            "cannot fit before the point data)")
    if minor >= 4 and len(head) >= 375:
        start_evlr, n_evlrs = struct.unpack_from("<QI", head, 235)
        n_points = struct.unpack_from("<Q", head, 247)[0] or n_points
        if n_evlrs and (start_evlr > size or n_evlrs * 60 > size - start_evlr):
            raise SequenceError(f"{name}: corrupt LAS header ({n_evlrs} extended records "
                                "cannot fit in the file)")
    if not compressed and n_points * record_length > size - offset_points:
        raise SequenceError(f"{name}: truncated LAS file ({n_points} points of "
                            f"{record_length} bytes do not fit in {size} bytes)")


def read_las(name: str, src: Source) -> RawFrame:
    """LAS/LAZ scanner data through laspy (LAZ needs the lazrs backend)."""
    import laspy

    if isinstance(src, bytes | bytearray):
        head, size = bytes(src[:375]), len(src)
    else:
        with open(src, "rb") as f:
            head, size = f.read(375), Path(src).stat().st_size
    check_las_header(name, head, size, compressed=Path(name).suffix.lower() == ".laz")
    with _as_file(src) as f:
        try:
            las = laspy.read(f)
        except laspy.errors.LaspyException as exc:
            msg = str(exc)
            if "backend" in msg.lower() or "laz" in msg.lower():
                raise SequenceError(
                    f"{name}: cannot decompress LAZ ({msg}); install the 'lazrs' package"
                ) from exc
            raise SequenceError(f"{name}: not a readable LAS/LAZ file ({msg})") from exc
        except Exception as exc:
            raise SequenceError(f"{name}: not a readable LAS/LAZ file ({exc})") from exc
    return RawFrame(np.asarray(las.xyz, dtype=np.float64).reshape(-1, 3))


READERS: dict[str, Callable[[str, Source], RawFrame]] = {
    "ply": read_ply,
    "obj": read_obj,
    "xyz": read_xyz,
    "npy": read_npy,
    "pcd": read_pcd,
    "las": read_las,
    "laz": read_las,
}


def read_frame(name: str, src: Source) -> RawFrame:
    """Read one frame file by its extension; SequenceError names the file on failure."""
    fmt = frame_format(name)
    if fmt is None:
        raise SequenceError(
            f"{name}: unsupported file type {Path(name).suffix or '(no extension)'!r}; "
            f"supported: {', '.join(sorted(FRAME_FORMATS))}"
        )
    try:
        return READERS[fmt](name, src)
    except SequenceError:
        raise
    except MemoryError as exc:
        raise SequenceError(f"{name}: too large to read into memory") from exc
    except Exception as exc:  # a malformed file that slipped past the reader's own checks
        raise SequenceError(f"{name}: not a readable {fmt.upper()} file ({exc})") from exc


# ----------------------------------------------------------------------------- writers


def write_ply(
    path: Path, points: np.ndarray, faces: np.ndarray | None = None, binary: bool = True
) -> None:
    """Write points (N, 3) (and triangle faces (F, 3)) as a PLY file."""
    from plyfile import PlyData, PlyElement

    pts = np.asarray(points, dtype=np.float32)
    vert = np.empty(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    vert["x"], vert["y"], vert["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    elements = [PlyElement.describe(vert, "vertex")]
    if faces is not None:
        fa = np.empty(len(faces), dtype=[("vertex_indices", "i4", (3,))])
        fa["vertex_indices"] = np.asarray(faces, dtype=np.int32)
        elements.append(PlyElement.describe(fa, "face"))
    PlyData(elements, text=not binary).write(str(path))


def write_obj(path: Path, points: np.ndarray, faces: np.ndarray | None = None) -> None:
    """Write points (N, 3) (and triangle faces (F, 3)) as Wavefront OBJ text."""
    with open(path, "w") as f:
        np.savetxt(f, np.asarray(points, dtype=np.float64), fmt="v %.9g %.9g %.9g")
        if faces is not None:
            np.savetxt(f, np.asarray(faces, dtype=np.int64) + 1, fmt="f %d %d %d")


def write_xyz(path: Path, points: np.ndarray) -> None:
    """Write points (N, 3) as text, x y z per line."""
    np.savetxt(path, np.asarray(points, dtype=np.float64), fmt="%.9g")


def write_npy(path: Path, points: np.ndarray) -> None:
    """Write points (N, 3) float32 as .npy."""
    np.save(path, np.asarray(points, dtype=np.float32))


def write_pcd(path: Path, points: np.ndarray) -> None:
    """Write points (N, 3) float32 as a binary PCD file."""
    from pypcd4 import PointCloud

    PointCloud.from_xyz_points(np.asarray(points, dtype=np.float32)).save(path)


def write_las(path: Path, points: np.ndarray) -> None:
    """Write points (N, 3) as LAS (or LAZ, by the path's extension) with 1e-6 resolution."""
    import laspy

    pts = np.asarray(points, dtype=np.float64)
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets = pts.min(axis=0)
    header.scales = np.array([1e-6, 1e-6, 1e-6])
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.write(str(path))


def write_frame(
    path: Path, points: np.ndarray, faces: np.ndarray | None = None, binary: bool = True
) -> None:
    """Write one frame by the path's extension (faces only for PLY and OBJ)."""
    path = Path(path)
    fmt = frame_format(path.name)
    if fmt == "ply":
        write_ply(path, points, faces, binary=binary)
    elif fmt == "obj":
        write_obj(path, points, faces)
    elif fmt == "xyz":
        write_xyz(path, points)
    elif fmt == "npy":
        write_npy(path, points)
    elif fmt == "pcd":
        write_pcd(path, points)
    elif fmt in ("las", "laz"):
        write_las(path, points)
    else:
        raise ValueError(f"{path}: no writer for this extension")
