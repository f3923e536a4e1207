"""Atomic file writes: the one way every package replaces a file.

A file is written to a temporary name in its own directory, flushed to disk and moved over
its destination with os.replace, so a reader (or a crash) only ever sees the old file or
the whole new one, never half of one. It lives in curla_sim, the lowest layer, so that
curla_agent and curla_trainer use it too.
"""

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = 'wb') -> Iterator[IO]:
    """Open a temporary file that replaces `path` when the block ends without an error."""
    if mode not in ('w', 'wb'):
        raise ValueError(f"atomic_open writes whole files: mode 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Replace `path` with `text` atomically; returns the path."""
    with atomic_open(path, 'w') as f:
        f.write(text)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Replace `path` with `data` atomically; returns the path."""
    with atomic_open(path, 'wb') as f:
        f.write(data)
    return Path(path)
