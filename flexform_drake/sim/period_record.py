"""The discrete twin's record of the period boundaries, and the loggers that read it.

Every update of ``DiscreteFormationSystem`` writes the states it reaches at the period boundaries
into its context's ``PeriodRecord`` (a cache entry the update appends to, as Drake's
``VectorLogSink`` keeps its log); ``RecordSlice`` is one arm's (or controller's) rows of it, with
the ``FindLog`` of a logger.
"""

from __future__ import annotations

import dataclasses

import numpy as np


class PeriodRecord:
    """The states a context's updates reached at the period boundaries: ``rows[k]`` = x(k h) for
    ``first`` <= k < ``filled``. The rows are allocated at the first write, ``capacity`` of them (the
    run's boundaries), and grow as needed (a context made and copied before the run copies no rows)."""

    def __init__(self, num_states: int, capacity: int):
        self.rows = np.empty((0, num_states))
        self.capacity = max(capacity, 1)
        self.first = self.filled = 0

    def write(self, k: int, values: np.ndarray) -> None:
        """Rows k .. k + len(values) - 1 become ``values``; the record then ends there. A write that
        does not continue the record (k before its first row or past its end: a run started again,
        or at another time) starts it again at k."""
        self.open(k, len(values))[:] = values
        self.close(k + len(values))

    def open(self, k: int, count: int) -> np.ndarray:
        """Rows k .. k + count - 1, to be written in place (a C-contiguous view), then ``close``d; the
        record restarts at k when k does not continue it (as ``write``)."""
        if not self.first <= k <= self.filled:
            self.first = self.filled = k
        end = k + count
        if end > len(self.rows):
            grown = np.empty((max(end, self.capacity, 2 * len(self.rows)), self.rows.shape[1]))
            grown[self.first:self.filled] = self.rows[self.first:self.filled]
            self.rows = grown
        self.filled = min(self.filled, k)  # the rows from k on are being rewritten
        return self.rows[k:end]

    def close(self, end: int) -> None:
        """The record ends at row ``end`` (the rows ``open``ed up to it are written)."""
        self.filled = end


class _PeriodLog:
    """Logged samples (times, rows x times), with the VectorLog methods simulate() reads."""

    def __init__(self, times, data):
        self._times, self._data = times, data

    def sample_times(self):
        return self._times

    def data(self):
        return self._data

    def num_samples(self):
        return len(self._times)


@dataclasses.dataclass(frozen=True)
class RecordSlice:
    """One manipulator's (or controller's) rows of the discrete twin's ``PeriodRecord``, as a logger:
    ``FindLog(root)`` gives x at every period boundary up to the context's time; a run the checks
    stopped ends at the stop's time and state."""

    system: object  # the DiscreteFormationSystem (its ``logged(context)``)
    rows: slice
    name: str

    def get_name(self) -> str:
        return self.name

    def FindLog(self, root_context):
        times, rows, stop = self.system.logged(self.system.GetMyContextFromRoot(root_context))
        if stop is None:
            return _PeriodLog(times, rows[:, self.rows].T)
        return _PeriodLog(np.append(times, stop[0]), np.column_stack([rows[:, self.rows].T, stop[1][self.rows]]))
