"""Results: a structured array (``time`` + ``component.variable`` columns) and the one CSV writer."""

import os
from dataclasses import dataclass, field
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SystemDescriptionError
from .files import replacing


@dataclass
class Result:
    """The outcome of :func:`cosim.simulate`.

    Attributes
    ----------
    values : numpy structured array
        ``time`` and one column per recorded ``component.variable``, of the dtype of its FMI
        type (Real float64, Integer and Enumeration int32, Boolean bool, String object; FMI 3.0:
        Float64 float64, Float32 float32, Int8..UInt64 int8..uint64, Enumeration int64).
    status : str
        ``"complete"``, ``"terminated"`` (an FMU ended the simulation itself) or
        ``"incomplete"`` (a failure stopped the run; ``values`` holds the rows computed before it).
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
    stats: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """True when the run completed (status ``"complete"``)."""
        return self.status == "complete"

    @property
    def columns(self) -> list[str]:
        """The column names: ``time``, then the recorded variables."""
        return list(self.values.dtype.names or ())

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]

    def __len__(self) -> int:
        return len(self.values)

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the values with :func:`write_csv`; returns the path written."""
        return write_csv(path, self.values)


from .fmitypes import DTYPES, column  # noqa: E402  (FMI 2.0 and 3.0 row types -> numpy dtypes)


def structured(
    time: np.ndarray,
    columns: Sequence[str],
    data: np.ndarray,
    types: Iterable[str] | None = None,
    strings: Mapping[str, Sequence[str]] | None = None,
) -> np.ndarray:
    """Build the structured array from a 1-D time vector and a 2-D data block: one column
    per name, of the dtype of its FMI type (float64, int32, bool, or object for String,
    whose values come from ``strings``)."""
    types = list(types or ["Real"] * len(columns))
    dtype = np.dtype([("time", np.float64)] + [(c, DTYPES[t]) for c, t in zip(columns, types)])
    out = np.empty(len(time), dtype=dtype)
    out["time"] = time
    for j, (c, t) in enumerate(zip(columns, types)):
        if t == "String":
            out[c] = (strings or {}).get(c, [""] * len(time))
        elif t == "Real":
            out[c] = data[:, j]
        else:
            out[c] = column(t, data[:, j])
    return out


def _literal(value: object) -> str:
    """A CSV cell as fmpy's ``write_csv`` writes it (``str`` of the value; a float as its
    shortest round-trip repr); a string with a comma, quote or line break is quoted."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, bool):
        return "True" if value else "False"
    if isinstance(value, str):
        if any(ch in value for ch in ',"\n\r'):
            return '"' + value.replace('"', '""') + '"'
        return value
    return str(value)


CSV_CHUNK_ROWS = 2000  # rows formatted at a time: memory does not grow with the run
# what a column name may not hold: fmpy.util.read_csv splits the header at every comma and
# strips quotes only at the ends of a name, so it cannot read such a name back
CSV_NAME_FORBIDDEN = {",": "a comma", '"': "a double quote", "\n": "a line break", "\r": "a line break"}


def check_csv_names(names: Iterable[str]) -> None:
    """Refuse, naming it, a column that fmpy.util.read_csv could not read back by its name."""
    for name in names:
        bad = sorted({word for ch, word in CSV_NAME_FORBIDDEN.items() if ch in name})
        if bad:
            raise SystemDescriptionError(
                f"column {name!r}",
                f"holds {' and '.join(bad)}, which a result "
                "CSV cannot name (fmpy.util.read_csv would misread the header)",
                "component and variable names without commas, double quotes and line breaks, or no output_file=",
            )


def csv_header(names: Iterable[str]) -> str:
    """The header line of a result CSV: every name quoted as RFC 4180 quotes (a double quote
    doubled)."""
    return ",".join('"' + n.replace('"', '""') + '"' for n in names) + "\n"


def write_csv(path: str | os.PathLike[str], values: np.ndarray) -> Path:
    """Write a structured array as CSV the way ``fmpy.util.write_csv`` does: quoted column
    names, then ``str`` of each value (a float as the shortest string that round-trips a
    float64, so ``fmpy.util.read_csv`` reads Real columns back exactly; Booleans as
    True/False). Streamed in chunks to a temporary file in the same folder and renamed at
    the end, so an interruption never leaves a half-written file and a long run needs no
    second copy of its rows as text. A column name fmpy could not read back is refused
    first (:func:`check_csv_names`; :func:`cosim.simulate` checks before the first step).
    """
    path = Path(path)
    names = values.dtype.names
    assert names is not None, "write_csv writes a structured array"
    check_csv_names(names)
    with replacing(path) as tmp, open(tmp, "w", newline="") as f:
        f.write(csv_header(names))
        for start in range(0, len(values), CSV_CHUNK_ROWS):
            chunk = values[start : start + CSV_CHUNK_ROWS]
            cols = [chunk[n].tolist() for n in names]
            f.write("".join(",".join(map(_literal, row)) + "\n" for row in zip(*cols)))
    return path


def empty_values() -> np.ndarray:
    """The values of a run that recorded no row: a structured array with no field and no row."""
    return structured(np.empty(0), [], np.empty((0, 0)))
