"""Atomic file writes: everything is written to a temporary file beside its target and renamed
into place, so a reader never sees a partial file; reading JSON back; checks of user-given names
and paths."""

from __future__ import annotations

import contextlib
import json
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


def write_json(path, obj) -> None:
    """Write ``obj`` as JSON (indented by one) to ``path``, atomically."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(obj, f, indent=1)


def read_json(path):
    """The parsed JSON file ``path``, or None where it is missing or not valid JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_+-")


def check_name(name: str, what: str, longest: int = 64) -> str:
    """``name``, checked to be one plain path component (letters, digits, '_', '+', '-'; at most
    ``longest`` characters, starting with a letter or digit): raises ValueError naming ``what``
    otherwise. For user-supplied names that become file or folder names."""
    if not isinstance(name, str) or not name or len(name) > longest \
            or not set(name) <= _NAME_CHARS or not name[0].isalnum():
        raise ValueError(f"{what} {name!r} is not a plain name: use 1 to {longest} letters, "
                         f"digits, '_', '+' or '-', starting with a letter or digit")
    return name


def inside(folder, path) -> Path:
    """``path``, checked to lie inside ``folder`` once resolved (no '..' or link leads out)."""
    folder, resolved = Path(folder).resolve(), Path(path).resolve()
    if folder != resolved and folder not in resolved.parents:
        raise ValueError(f"{path} lies outside {folder}")
    return Path(path)
