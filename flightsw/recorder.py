"""Buffered CSV record writer: preallocated float64 ring in the cycle, formatting outside it.

``row()`` returns the next row (a numpy view, created once at construction) for the caller to
fill in place; ``commit()`` publishes it. ``flush()`` (called by the service once per second,
outside the cycle) formats every committed row and appends it to
``<dir>/<stem>-<UTC timestamp>-<pid>.csv`` (one new file per process start, opened exclusively
so nothing is ever overwritten; header once), then fsyncs. Rows are lost only if more than
``capacity`` rows are committed between two flushes; those are counted in ``overflows`` (the
oldest rows are overwritten; the ``row`` column, if present, shows the gap).
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Sequence

import numpy as np


def _format_rows(block: np.ndarray) -> str:
    """The rows as CSV lines, each value as ``repr(float(v))`` (the shortest round-trip form).

    Formatting is the flush's whole cost, and about 40 % of a log's values repeat the row
    before in the same column (flags, states, held commands): only values whose bits differ
    from the row above are formatted, the others reuse the string above (identical bits,
    identical text; -0.0 and NaN payloads included). tolist() converts to Python floats in C."""
    rows, cols = block.shape
    bits = block.view(np.int64)
    changed = np.empty((rows, cols), dtype=bool)
    changed[0] = True
    np.not_equal(bits[1:], bits[:-1], out=changed[1:])
    flat = changed.ravel()
    text = np.empty(rows * cols, dtype=object)
    text[flat] = list(map(repr, block.ravel()[flat].tolist()))
    src = np.where(changed, np.arange(rows)[:, None], 0)       # the row each value's text is on
    np.maximum.accumulate(src, axis=0, out=src)
    grid = text.reshape(rows, cols)[src, np.arange(cols)]
    join = ",".join
    return "\n".join([join(r) for r in grid.tolist()])


class Recorder:
    def __init__(self, directory, stem: str, columns: Sequence[str], capacity: int = 256):
        if capacity < 1:
            raise ValueError("capacity: must be >= 1")
        cols = list(columns)
        if not cols or len(set(cols)) != len(cols):
            raise ValueError("columns: must be non-empty and unique")
        for c in cols:
            if not c or any(ch in c for ch in ',"\n\r'):
                raise ValueError(f"columns: invalid column name {c!r}")
        self.directory = Path(directory)
        self.stem = stem
        self.columns = tuple(cols)
        self.capacity = capacity
        self._buf = np.zeros((capacity, len(cols)))
        self._rows = [self._buf[k] for k in range(capacity)]    # views made once
        # successor of each index, as int objects made once: ``self._head + 1`` would create a
        # new int per commit once past 256 (CPython caches only small ints)
        self._succ = list(range(1, capacity + 1))
        self._succ[-1] = 0
        self._plus1 = list(range(1, capacity + 2))
        self._head = 0          # next slot to fill
        self._count = 0         # committed, not yet flushed
        self.overflows = 0.0    # a float: incrementing it never allocates (ints > 256 would)
        self.rows_written = 0
        self.path: Path | None = None
        self._fh = None
        self.closed = False

    def row(self) -> np.ndarray:
        """The next row to fill in place (valid until commit())."""
        return self._rows[self._head]

    def commit(self) -> None:
        self._head = self._succ[self._head]
        if self._count == self.capacity:
            self.overflows += 1.0
        else:
            self._count = self._plus1[self._count]

    def _open(self):
        self.directory.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        k = 0
        while True:
            name = f"{self.stem}-{stamp}-{os.getpid()}" + (f"-{k}" if k else "") + ".csv"
            p = self.directory / name
            try:
                fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
                break
            except FileExistsError:
                k += 1
        self._fh = os.fdopen(fd, "w", buffering=1 << 16)
        self._fh.write(",".join(self.columns) + "\n")
        self.path = p

    def flush(self) -> int:
        """Append the committed rows to the file and fsync. Returns the number written.

        After close() it does nothing (a late flush must not start a second, empty file).
        """
        if self.closed:
            return 0
        n = self._count
        if n == 0 and self._fh is not None:
            return 0
        if self._fh is None:
            self._open()
        start = (self._head - n) % self.capacity
        end = start + n
        if end <= self.capacity:
            block = self._buf[start:end]
        else:
            block = np.concatenate((self._buf[start:], self._buf[:end - self.capacity]))
        self._count = 0
        if n:
            self._fh.write(_format_rows(block) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.rows_written += n
        return n

    def close(self) -> None:
        if self.closed:
            return
        if self._count or self._fh is None:
            self.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self.closed = True
