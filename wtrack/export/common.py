"""Shared pieces of the writers: safe output paths and atomic replacement."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


class OutputError(ValueError):
    """An output path that cannot be written."""


def check_writable(path: str | Path, *, directory: bool = False) -> Path:
    """Fail early (before any tracking) when ``path`` cannot be written.

    Args:
        directory: the path is a folder to create or fill (BVH files) rather than a file.
    """
    p = Path(path)
    if directory:
        if p.exists() and not p.is_dir():
            raise OutputError(f"{p}: exists and is not a directory")
        parent = p if p.exists() else p.parent
    else:
        if p.is_dir():
            raise OutputError(f"{p}: is a directory, not a file name")
        parent = p.parent
    parent = parent if str(parent) else Path(".")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"{p}: cannot write there ({probe} is not a writable directory)")
    return p


@contextmanager
def atomic_path(path: str | Path, suffix: str | None = None):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    An interrupted or failed export never leaves a truncated file under the final name.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=suffix or p.suffix, dir=p.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the result should look like any other file written
    try:
        yield Path(tmp)
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
