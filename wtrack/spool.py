"""A recording's per-frame arrays on disk: fixed-size float64 rows appended to one temporary file, read back by row
index. Keeps a long run's memory flat: what stays in RAM per person-frame is a row index, a frame number, a status
byte and a confidence (21 bytes instead of about 2 KB of arrays)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

SPOOL_PREFIX = ".wtrack-spool-"
"""File name prefix of spool files (hidden; removed when the recording closes; stale ones by a later run)."""

_FLUSH_ROWS = 256


class Spool:
    """Rows of ``fields`` (name → shape) appended to a temporary file in ``directory`` (the system's when None).

    Rows are buffered in memory and written ``_FLUSH_ROWS`` at a time; reads see every appended row.
    """

    def __init__(self, fields: dict[str, tuple[int, ...]], directory: str | Path | None = None) -> None:
        self.fields = {k: tuple(v) for k, v in fields.items()}
        self._slices, start = {}, 0
        for name, shape in self.fields.items():
            n = int(np.prod(shape))
            self._slices[name] = (start, start + n)
            start += n
        self.width = start
        fd, name = tempfile.mkstemp(prefix=SPOOL_PREFIX, suffix=".bin", dir=directory)
        self.path = Path(name)
        self._file = os.fdopen(fd, "wb")
        self._pending: list[np.ndarray] = []
        self.rows = 0

    def append(self, **values) -> int:
        """Add one row (each field an array of its shape); returns its index."""
        row = np.empty(self.width)
        for name, (a, b) in self._slices.items():
            row[a:b] = np.asarray(values[name], dtype=np.float64).reshape(-1)
        self._pending.append(row)
        if len(self._pending) >= _FLUSH_ROWS:
            self.flush()
        self.rows += 1
        return self.rows - 1

    def flush(self) -> None:
        if self._pending and not self._file.closed:
            self._file.write(np.stack(self._pending).tobytes())
            self._file.flush()
            self._pending = []

    def read(self, rows: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of rows ``rows`` [N] → [N, *shape] float64 (a copy)."""
        rows = np.asarray(rows, dtype=np.int64)
        shape = self.fields[name]
        if len(rows) == 0:
            return np.zeros((0, *shape))
        self.flush()
        a, b = self._slices[name]
        mm = np.memmap(self.path, dtype=np.float64, mode="r", shape=(self.rows, self.width))
        try:
            out = np.array(mm[rows, a:b])
        finally:
            del mm  # unmapped: the pages read leave this process's resident set
        return out.reshape((len(rows), *shape))

    def close(self) -> None:
        """Remove the file (idempotent)."""
        if not self._file.closed:
            self._file.close()
        self.path.unlink(missing_ok=True)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass


class SpoolColumn:
    """One field of a track's rows in a :class:`Spool`, list-like: ``len``, ``col[k]`` (an array), ``col[a:b]``
    and ``col.take(idx)`` (columns), iteration, and ``np.asarray(col)`` ([F, *shape], one read)."""

    def __init__(self, spool: Spool, rows, name: str) -> None:
        self.spool, self.rows, self.name = spool, rows, name

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return SpoolColumn(self.spool, self.rows[k], self.name)
        return self.spool.read(np.array([self.rows[k]]), self.name)[0]

    def take(self, idx) -> SpoolColumn:
        return SpoolColumn(self.spool, self._row_array()[np.asarray(idx, dtype=np.int64)], self.name)

    def __iter__(self):
        for start in range(0, len(self), 1024):  # in blocks: one read per block, not per row
            yield from self.spool.read(self._row_array()[start : start + 1024], self.name)

    def _row_array(self) -> np.ndarray:
        # A copy, not a view: a view would pin the growing array('q') of a track still being recorded.
        return np.array(self.rows, dtype=np.int64)

    def __array__(self, dtype=None, copy=None):
        out = self.spool.read(self._row_array(), self.name)
        return out if dtype is None else out.astype(dtype)


STATUS_CODES = ("new", "tracked", "lost")


class StatusColumn:
    """Per-frame statuses stored one byte each; list-like over the strings (``==`` compares with a list)."""

    def __init__(self, codes: bytearray | None = None) -> None:
        self.codes = bytearray() if codes is None else codes

    def append(self, status: str) -> None:
        self.codes.append(STATUS_CODES.index(status))

    def __len__(self) -> int:
        return len(self.codes)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return StatusColumn(self.codes[k])
        return STATUS_CODES[self.codes[k]]

    def take(self, idx) -> StatusColumn:
        return StatusColumn(bytearray(self.codes[int(i)] for i in idx))

    def __iter__(self):
        return (STATUS_CODES[c] for c in self.codes)

    def __eq__(self, other) -> bool:
        return list(self) == list(other)

    def __repr__(self) -> str:
        return f"StatusColumn({list(self)!r})"


def remove_stale_spools(directory: str | Path, older_than_s: float = 600.0) -> None:
    """Remove spool files a killed run (SIGKILL) left in ``directory``, older than ``older_than_s``."""
    import time

    d = Path(directory)
    if not d.is_dir():
        return
    now = time.time()
    for p in d.glob(f"{SPOOL_PREFIX}*.bin"):
        try:
            if now - p.stat().st_mtime > older_than_s:
                p.unlink()
        except OSError:
            pass
