"""Atomic file writes: everything is written to a temporary file beside its target and renamed
into place, so a reader never sees a partial file."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish(tmp, path) -> None:
    """Rename the finished temporary file ``tmp`` to ``path``, with the permissions a plain
    ``open(path, "w")`` would have given it (mkstemp makes files private, 0600)."""
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside ``path`` to write to; published as ``path`` when the block ends
    without error, removed otherwise. It is hidden (a leading dot: no glob of the folder's files
    sees it) and keeps the suffix, for writers that choose the format by it (matplotlib,
    imageio)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=path.suffix)
    os.close(fd)
    try:
        yield tmp
        publish(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
