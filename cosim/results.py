"""Results: a structured array (``time`` + ``component.variable`` columns) and the one CSV writer."""
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Result:
    """The outcome of :func:`cosim.simulate`.

    Attributes
    ----------
    values : numpy structured array
        ``time`` and one float64 column per recorded ``component.variable``.
    status : str
        ``"complete"`` or ``"incomplete"`` (a failure stopped the run; ``values`` holds the
        rows computed before it).
    message : str
        Why the run is incomplete, or a summary.
    stats : dict
        ``steps`` (accepted macro steps), ``rejected``, ``do_step_calls``, ``wall_time`` ...
    settings : dict
        The experiment: start, stop, step size, method, output interval ...
    """

    values: np.ndarray
    status: str = "complete"
    message: str = ""
    stats: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    @property
    def success(self):
        return self.status == "complete"

    @property
    def columns(self):
        return list(self.values.dtype.names)

    def __getitem__(self, name):
        return self.values[name]

    def __len__(self):
        return len(self.values)

    def to_csv(self, path):
        """Write the values with :func:`write_csv`; returns the path written."""
        return write_csv(path, self.values)


def structured(time, columns, data):
    """Build the structured array from a 1-D time vector and a 2-D data block."""
    dtype = np.dtype([("time", np.float64)] + [(c, np.float64) for c in columns])
    out = np.empty(len(time), dtype=dtype)
    out["time"] = time
    for j, c in enumerate(columns):
        out[c] = data[:, j]
    return out


def write_csv(path, values):
    """Write a structured array as CSV that ``fmpy.util.read_csv`` reads back exactly.

    The header quotes the column names; every number is written with ``repr`` (the
    shortest string that round-trips a float64). The file is written to a temporary name
    and renamed, so an interruption never leaves a half-written file.
    """
    path = Path(path)
    names = values.dtype.names
    lines = [",".join(f'"{n}"' for n in names)]
    cols = [values[n].tolist() for n in names]
    lines.extend(",".join(map(repr, row)) for row in zip(*cols))
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def atomic_write_text(path, text):
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path, data):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
