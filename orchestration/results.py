"""Results of a run: a CSV streamed row by row, read back as a structured numpy array.

CSV conventions of the FMI cross-check rules: a quoted header, ``time`` first, one row per
communication point, columns ``component.variable``. Rows are flushed as they come, so a run that
fails keeps everything up to the failure.
"""

import csv

import numpy as np


class CSVSink:
    """Callable sink writing rows to ``path`` and keeping them in memory (unless ``keep=False``)."""

    def __init__(self, path, columns, keep=True, flush_every=500):
        self.path = path
        self.columns = list(columns)
        self._f = open(path, "w", newline="")
        self._w = csv.writer(self._f, quoting=csv.QUOTE_NONE, escapechar="\\")
        self._f.write(",".join(f'"{c}"' for c in self.columns) + "\n")
        self.rows = [] if keep else None
        self.count = 0
        self._flush_every = flush_every

    def __call__(self, row):
        self._f.write(",".join(map(repr, map(float, row))) + "\n")   # map: no generator frame per value
        if self.rows is not None:
            self.rows.append(row)
        self.count += 1
        if self.count % self._flush_every == 0:
            self._f.flush()

    def close(self):
        if not self._f.closed:
            self._f.close()

    def array(self):
        """Rows kept so far as a structured array with the column names as fields."""
        return as_structured(self.columns, self.rows or [])


def as_structured(columns, rows):
    data = np.array(rows, dtype=float).reshape(-1, len(columns))
    out = np.empty(len(data), dtype=[(c, float) for c in columns])
    for i, c in enumerate(columns):
        out[c] = data[:, i]
    return out


def read_csv(path):
    """Read a results.csv back into a structured array (names unquoted)."""
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return as_structured(header, data)
