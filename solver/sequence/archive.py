"""Reading zip archives of per-frame files safely, without extracting them to disk.

Every member name is checked (no absolute paths, drive letters or `..`), the
member count, the total declared uncompressed size and each member's
compression ratio (whatever its size) are capped from the central directory
BEFORE any member is decompressed, and members are decompressed into memory
one at a time with the declared size enforced. Hidden and system files (`__MACOSX/`, `.DS_Store`,
`Thumbs.db`, names starting with a dot) are skipped.
"""

from __future__ import annotations

import re
import stat
import zipfile
from collections.abc import Iterator
from pathlib import PurePosixPath

from solver.sequence.validate import SequenceError, SequenceLimits

SYSTEM_NAMES = {"__macosx", ".ds_store", "thumbs.db", "desktop.ini", "icon\r"}
_DRIVE = re.compile(r"^[a-zA-Z]:")


def is_ignored(name: str) -> bool:
    """True for hidden or operating-system files (any path component)."""
    parts = PurePosixPath(name.replace("\\", "/")).parts
    return any(p.lower() in SYSTEM_NAMES or p.startswith(".") for p in parts)


def check_member_name(name: str, source: str) -> str:
    """The member's normalised relative path; SequenceError for unsafe names."""
    norm = name.replace("\\", "/")
    if "\x00" in norm:
        raise SequenceError(f"{source}: member name {name!r} contains a NUL byte")
    if norm.startswith("/") or _DRIVE.match(norm):
        raise SequenceError(f"{source}: member {name!r} has an absolute path; refused")
    parts = [p for p in norm.split("/") if p not in ("", ".")]
    if ".." in parts:
        raise SequenceError(f"{source}: member {name!r} points outside the archive ('..'); refused")
    return "/".join(parts)


def checked_members(
    zf: zipfile.ZipFile, limits: SequenceLimits, source: str
) -> list[tuple[str, zipfile.ZipInfo]]:
    """Check the whole central directory; return (relative name, info) of regular, visible files."""
    infos = zf.infolist()
    if len(infos) > limits.zip_max_members:
        raise SequenceError(
            f"{source}: archive has {len(infos)} members; at most {limits.zip_max_members} "
            "are allowed"
        )
    total = 0
    kept: list[tuple[str, zipfile.ZipInfo]] = []
    for info in infos:
        rel = check_member_name(info.filename, source)
        mode = info.external_attr >> 16
        if stat.S_ISLNK(mode):
            raise SequenceError(f"{source}: member {info.filename!r} is a symbolic link; refused")
        if info.is_dir() or not rel:
            continue
        if info.flag_bits & 0x1:
            raise SequenceError(f"{source}: member {info.filename!r} is encrypted; refused")
        total += info.file_size
        if total > limits.zip_max_uncompressed_bytes:
            raise SequenceError(
                f"{source}: archive expands to more than {limits.zip_max_uncompressed_bytes} "
                "bytes; refused (zip bomb?)"
            )
        if info.file_size > limits.max_file_bytes:
            raise SequenceError(
                f"{source}: member {info.filename!r} expands to {info.file_size} bytes; at most "
                f"{limits.max_file_bytes} are allowed per file"
            )
        ratio = info.file_size / max(info.compress_size, 1)
        if ratio > limits.zip_max_ratio:
            raise SequenceError(
                f"{source}: member {info.filename!r} has a compression ratio of {ratio:.0f}:1 "
                f"(at most {limits.zip_max_ratio:.0f}:1 allowed); refused (zip bomb?)"
            )
        if is_ignored(rel):
            continue
        kept.append((rel, info))
    return kept


def read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, source: str) -> bytes:
    """Decompress one member into memory, refusing more bytes than its declared size."""
    chunks: list[bytes] = []
    size = 0
    try:
        with zf.open(info) as f:
            while chunk := f.read(1 << 20):
                size += len(chunk)
                if size > info.file_size:
                    raise SequenceError(
                        f"{source}: member {info.filename!r} expands beyond its declared size"
                    )
                chunks.append(chunk)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError) as exc:
        raise SequenceError(f"{source}: member {info.filename!r} is corrupt ({exc})") from exc
    except NotImplementedError as exc:  # unsupported compression method
        raise SequenceError(f"{source}: member {info.filename!r}: {exc}") from exc
    return b"".join(chunks)


def open_zip(src: object, source: str) -> zipfile.ZipFile:
    """Open a zip from a path or a binary file object; SequenceError if it is not one."""
    try:
        return zipfile.ZipFile(src)  # type: ignore[arg-type]
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise SequenceError(f"{source}: not a readable zip archive ({exc})") from exc


def iter_members(
    zf: zipfile.ZipFile, limits: SequenceLimits, source: str
) -> Iterator[tuple[str, bytes]]:
    """(relative name, bytes) of every checked member, decompressed one at a time."""
    for rel, info in checked_members(zf, limits, source):
        yield rel, read_member(zf, info, source)
