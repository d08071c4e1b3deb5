"""A fixed-size ring of telemetry rows: it feeds the plots, the WebSocket and the CSV.

Memory is allocated once (``capacity`` rows of float64), so a session's state stays
bounded however long it runs. Writing a row costs one numpy row assignment.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from app.core.row import FIELDS, to_csv


class TelemetryRing:
    """Rows of named float columns, oldest overwritten first."""

    def __init__(self, columns: Sequence[str], capacity: int) -> None:
        if capacity < 2:
            raise ValueError("capacity must be at least 2")
        self.columns = tuple(columns)
        self.capacity = capacity
        self._data = np.zeros((capacity, len(self.columns)))
        self._next = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def clear(self) -> None:
        self._next = 0
        self._count = 0

    def append(self, row: Sequence[float]) -> None:
        self._data[self._next] = row
        self._next = (self._next + 1) % self.capacity
        if self._count < self.capacity:
            self._count += 1

    def extend(self, rows: np.ndarray) -> None:
        """Append many rows at once (oldest first).

        Called for every bike at the loop's rate with a row or two: one slice
        assignment when the block does not wrap (numpy's per-call cost is most of it).
        """
        n = len(rows)
        if n == 0:
            return
        cap = self.capacity
        if n > cap:
            rows, n = rows[-cap:], cap
        start = self._next
        end = start + n
        if end <= cap:
            self._data[start:end] = rows
        else:
            first = cap - start
            self._data[start:] = rows[:first]
            self._data[:n - first] = rows[first:]
        self._next = end % cap
        self._count = min(cap, self._count + n)

    def last_rows(self, n: int | None = None) -> np.ndarray:
        """The newest ``n`` rows (all if None), oldest first, as a copy."""
        n = self._count if n is None else max(0, min(n, self._count))
        if n == 0:
            return np.empty((0, len(self.columns)))
        end = self._next
        start = end - n
        if start >= 0:
            return self._data[start:end].copy()
        return np.concatenate((self._data[start:], self._data[:end]))

    def since(self, t_s: float, time_column: str = "t_s") -> np.ndarray:
        """Rows whose time is after ``t_s``."""
        rows = self.last_rows()
        if rows.size == 0:
            return rows
        col = self.columns.index(time_column)
        return rows[rows[:, col] > t_s]

    def last_seconds(self, seconds: float, time_column: str = "t_s",
                     max_rows: int | None = None) -> np.ndarray:
        """Rows of the last ``seconds`` of time, oldest first, copying only those.

        With ``max_rows``, every k-th row so that at most about that many come back
        (plots ask often and draw a few hundred points).
        """
        if self._count == 0:
            return np.empty((0, len(self.columns)))
        col = self.columns.index(time_column)
        tail = self.last_rows(2)
        step = tail[-1, col] - tail[0, col] if len(tail) == 2 else 0.0
        n = self._count if step <= 0.0 else min(self._count, int(seconds / step) + 2)
        stride = max(1, n // max_rows) if max_rows else 1
        # Pick the rows by position in the ring, newest last: no copy of the rest.
        offsets = np.arange(n - 1, -1, -stride)[::-1]
        rows = self._data[(self._next - n + offsets) % self.capacity]
        return rows[rows[:, col] >= rows[-1, col] - seconds]

    def to_csv(self, rows: np.ndarray) -> str:
        """``rows`` (``Row`` columns) as the one CSV layout, at full precision."""
        if self.columns != FIELDS:
            raise ValueError("only a ring of Row columns writes the telemetry CSV")
        return to_csv(rows.tolist())
