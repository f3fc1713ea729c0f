"""Writing the solver's files so that no reader ever sees half of one, and so that
a run which lost its claim on a job writes nothing more.

Every file appears by a rename (`replace`) and disappears by `remove`; both run
inside the current *write guard*, a context manager the caller may install with
`guarded_writes`. The worker installs one that checks, in the same database
transaction, that its lease on the job still holds (a fencing token), so a
takeover cannot slip in between the check and the rename. Without a guard (the
CLI, the API) both are plain file operations.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from contextvars import ContextVar
from pathlib import Path

WriteGuard = Callable[[], AbstractContextManager[object]]
_guard: ContextVar[WriteGuard | None] = ContextVar("tcsr_write_guard", default=None)


@contextmanager
def guarded_writes(guard: WriteGuard) -> Iterator[None]:
    """Run every `replace` and `remove` of this thread (context) inside guard()."""
    token = _guard.set(guard)
    try:
        yield
    finally:
        _guard.reset(token)


def _current() -> AbstractContextManager[object]:
    guard = _guard.get()
    return contextlib.nullcontext() if guard is None else guard()


def replace(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """os.replace(tmp, path) inside the current write guard (which may raise)."""
    with _current():
        os.replace(tmp, path)


def remove(path: Path) -> None:
    """Remove a file (no error if absent) inside the current write guard."""
    if not path.exists():
        return
    with _current():
        path.unlink(missing_ok=True)


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """write(tmp) to a temporary name of its own beside `path`, sync it, then
    rename it onto path: a crash leaves no half file, and two writers (a job's
    stale second run, say) never share a temporary file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
