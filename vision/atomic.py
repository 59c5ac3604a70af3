"""Atomic file writes with the permissions of an ordinary new file.

Every file the project writes (images, JSON records, reports, figures, calibrations, PDFs) goes through here:
the data is written to a temporary file in the target's folder, flushed to disk, given the mode a file created
by ``open`` would get under the current umask (``tempfile.mkstemp`` alone would leave it 0600, unreadable to a
colleague or a web server), and moved into place with ``os.replace``. A reader sees the old file or the new
one, never a torn one, and a failure leaves the existing file untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

__all__ = ["file_mode", "staged_file", "write_files_atomically"]


def file_mode() -> int:
    """Permissions of a newly created file under the current umask (0o666 less the umask)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _temporary(path: Path) -> str:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    return tmp


def write_files_atomically(files: Sequence[tuple[Path, bytes]]) -> None:
    """Write every (path, data) atomically, in order: all are staged as temporary files in their target
    folders first, then each is moved into place with ``os.replace``. A failure while staging leaves
    every existing file untouched; temporary files are removed on failure."""
    staged: list[tuple[str, Path]] = []
    mode = file_mode()
    try:
        for path, data in files:
            tmp = _temporary(Path(path))
            staged.append((tmp, Path(path)))
            with open(tmp, "wb") as fh:
                os.fchmod(fh.fileno(), mode)
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        while staged:
            tmp, path = staged[0]
            os.replace(tmp, path)
            staged.pop(0)
    finally:
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


@contextlib.contextmanager
def staged_file(path: str | Path) -> Iterator[str]:
    """For writers that need a file name (``Figure.savefig``, a PDF writer): yields a temporary name in
    ``path``'s folder (created if missing); when the block ends normally the file gets :func:`file_mode` and
    replaces ``path``; on an exception it is removed and ``path`` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    try:
        yield tmp
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
