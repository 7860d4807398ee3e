"""Atomic file output: write to a temporary file in the target's folder, then rename.

A reader (or a resumed sweep) never sees a half-written file: either the old content, or the
complete new one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

#: The process's umask, read once (os.umask can only be read by setting it).
_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def _replacing(target: Path) -> Iterator[tuple[BinaryIO, Path]]:
    """A new file next to ``target``, open for binary writing, and its path; when the block
    ends without an exception the file is closed and replaces ``target``, else it is removed."""
    fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as file:
            yield file, tmp
        # mkstemp makes the file private (0600); give it the mode an ordinary open() would.
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``target``; on success it replaces ``target``.

    On an exception the temporary file is removed and ``target`` is left untouched.
    """
    with _replacing(Path(target)) as (file, tmp):
        file.close()   # the caller opens the path itself
        yield tmp


def atomic_write_bytes(target: str | os.PathLike[str], payload: bytes) -> None:
    """Write ``payload`` to ``target`` atomically."""
    # Through the new file's own descriptor: reopening it by name would truncate it, and ext4
    # then writes a truncated file back to disk when it is closed.
    with _replacing(Path(target)) as (file, _):
        file.write(payload)


def atomic_write_text(target: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 ``text`` to ``target`` atomically."""
    atomic_write_bytes(target, text.encode("utf-8"))
