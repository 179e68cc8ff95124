"""Results of a run: a CSV streamed row by row, read back as a structured numpy array.

CSV conventions of the FMI cross-check rules: a quoted header, ``time`` first, one row per
communication point, columns ``component.variable``. Rows are flushed as they come, so a run that
fails keeps everything up to the failure.

Columns keep their FMI type (as FMPy's results do): Real as float64, Integer and Enumeration as
int32, Boolean as bool, String as object (Python str); FMI 3.0's floats as float64, its integers
as int32 where they fit (Int8-32, UInt8-16), else as ``Int64`` (int64: UInt32, Int64 and the
64-bit FMI 3.0 Enumeration) or ``UInt64`` (uint64). In the CSV a Real is written with ``repr``
(round-trips exactly), an Integer in decimal, a Boolean as 1 / 0 and a String in double quotes
(a quote inside doubled, RFC 4180). The types are in metadata.json (``column_types``);
:func:`read_csv` takes them to read a typed CSV back.
"""

import csv

import numpy as np

#: FMI type -> numpy dtype of its results column (FMPy's choices)
DTYPES = {"Real": np.float64, "Integer": np.int32, "Enumeration": np.int32, "Boolean": np.bool_,
          "String": object, "Int64": np.int64, "UInt64": np.uint64}   # the last two: FMI 3.0


def _quote(text):
    return '"' + str(text).replace('"', '""') + '"'


_FORMAT = {"Real": lambda v: repr(float(v)), "Integer": lambda v: str(int(v)),
           "Enumeration": lambda v: str(int(v)), "Boolean": lambda v: "1" if v else "0",
           "Int64": lambda v: str(int(v)), "UInt64": lambda v: str(int(v)),
           "String": _quote}


class CSVSink:
    """Callable sink writing rows to ``path`` and keeping them in memory (unless ``keep=False``).

    ``types`` (one FMI type per column; default all Real) chooses how each value is written; an
    all-Real sink writes every value as ``repr(float(v))``, as before typed columns existed.
    """

    def __init__(self, path, columns, keep=True, flush_every=500, types=None):
        self.path = path
        self.columns = list(columns)
        self.types = list(types) if types is not None else ["Real"] * len(self.columns)
        if len(self.types) != len(self.columns):
            raise ValueError(f"{len(self.columns)} columns but {len(self.types)} types")
        self._formats = None if all(t == "Real" for t in self.types) else [_FORMAT[t] for t in self.types]
        self._f = open(path, "w", newline="")
        self._w = csv.writer(self._f, quoting=csv.QUOTE_NONE, escapechar="\\")
        self._f.write(",".join(f'"{c}"' for c in self.columns) + "\n")
        self.rows = [] if keep else None
        self.count = 0
        self._flush_every = flush_every

    def __call__(self, row):
        if self._formats is None:
            self._f.write(",".join(map(repr, map(float, row))) + "\n")   # map: no generator frame per value
        else:
            self._f.write(",".join([f(v) for f, v in zip(self._formats, row)]) + "\n")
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
        return as_structured(self.columns, self.rows or [], self.types)


def as_structured(columns, rows, types=None):
    """Rows (lists of values, one per column) as a structured array; ``types`` as in CSVSink."""
    if types is None or all(t == "Real" for t in types):
        data = np.array(rows, dtype=float).reshape(-1, len(columns))
        out = np.empty(len(data), dtype=[(c, float) for c in columns])
        for i, c in enumerate(columns):
            out[c] = data[:, i]
        return out
    dtype = [(c, DTYPES[t]) for c, t in zip(columns, types)]
    out = np.empty(len(rows), dtype=dtype)
    for i, (c, t) in enumerate(zip(columns, types)):
        col = [r[i] for r in rows]
        if t == "Boolean":
            col = [v if isinstance(v, bool) else str(v).strip() not in ("0", "false", "False") for v in col]
        out[c] = col
    return out


def read_csv(path, types=None):
    """Read a results.csv back into a structured array (names unquoted).

    ``types``: the FMI type of each column (metadata.json ``column_types``, a list or a dict by
    column name); without it every column is read as a float.
    """
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        if types is None:
            rows = None
        else:
            if isinstance(types, dict):
                types = [types.get(c, "Real") for c in header]
            rows = list(reader)
    if types is None or all(t == "Real" for t in types):
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        return as_structured(header, data)
    return as_structured(header, rows, types)
