"""Shared pieces of the writers: safe output paths and atomic replacement."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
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


STALE_SECONDS = 600.0
"""Temporaries of an output older than this are a killed run's leftovers (SIGKILL leaves them): removed."""


def remove_stale_temporaries(path: Path) -> None:
    """Remove the temporaries an earlier, killed run left beside ``path`` (``.<stem>.*<suffix>``, older than
    ``STALE_SECONDS``; a run still writing renews its own)."""
    for old in path.parent.glob(f".{path.stem}.*{path.suffix}"):
        if old.is_file() and time.time() - old.stat().st_mtime > STALE_SECONDS:
            old.unlink(missing_ok=True)


class OutputSet:
    """Outputs written as one set: each export writes into a temporary beside its final path, and only when every
    one succeeded are they all renamed into place (a failing USD export, say, leaves no new JSON either). A BVH
    folder then holds only this run's ``<prefix>_*.bvh`` files: older ones of the same prefix are removed.

    Use ``set.file(path)`` / ``set.folder(path)`` for the paths to write to, then ``set.commit()``; leaving the
    ``with`` block without committing removes the temporaries.
    """

    def __init__(self) -> None:
        self._files: list[tuple[Path, Path]] = []
        self._folders: list[tuple[Path, Path, str]] = []

    def __enter__(self) -> OutputSet:
        return self

    def file(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(p)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=p.suffix, dir=p.parent)
        os.close(fd)
        self._files.append((Path(tmp), p))
        return Path(tmp)

    def folder(self, path: str | Path, prefix: str = "person") -> Path:
        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        for old in p.glob(".wtrack.*"):
            if old.is_dir() and time.time() - old.stat().st_mtime > STALE_SECONDS:
                shutil.rmtree(old, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix=".wtrack.", dir=p))
        self._folders.append((tmp, p, prefix))
        return tmp

    def commit(self) -> None:
        umask = os.umask(0)
        os.umask(umask)
        for tmp, final in self._files:
            os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, final)
        for tmp, final, prefix in self._folders:
            for old in final.glob(f"{prefix}_*.bvh"):
                old.unlink()
            for new in tmp.iterdir():
                os.replace(new, final / new.name)
            tmp.rmdir()
        self._files, self._folders = [], []

    def __exit__(self, *exc) -> None:
        for tmp, _ in self._files:
            tmp.unlink(missing_ok=True)
        for tmp, _, _ in self._folders:
            for f in tmp.glob("*"):
                f.unlink(missing_ok=True)
            if tmp.exists():
                tmp.rmdir()
