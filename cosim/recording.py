"""Recording: the rows of a run (``time`` + the exchange's row layout + extra variables).

In the fixed-step loop the exchange writes straight into these rows (zero copy); String
values and variables recorded beside the connected outputs are added per row by
:meth:`Recorder.record_extra`. :meth:`Recorder.values` gives the structured array of
:mod:`cosim.results`.
"""

import ctypes

import numpy as np

from .fmitypes import to_slot
from .results import structured

_DOUBLE = ctypes.sizeof(ctypes.c_double)


class Recorder:
    """The recorded rows in one block of doubles: column 0 is ``time``, then the exchange's row
    layout, then the extra variables. The exchange writes straight into a row
    (:meth:`row_address`); for all-Real results :meth:`values` is a structured *view* of the
    block (no copy), so a run holds its recorded numbers once."""

    def __init__(self, exchange, extra, instances, resolved, capacity):
        self.exchange = exchange
        self.width = exchange.width
        self.columns = list(exchange.columns)
        self.types = list(exchange.types)
        self.extra = []  # (instance, variable, column) of scalars
        self.arrays = []  # (instance, variable, first column, elements) of FMI 3.0 arrays
        for rv in extra:
            rc = resolved.components[rv.component]
            col = len(self.columns)
            names = rv.columns if getattr(rv, "shape", ()) else [rv.path]
            self.columns.extend(names)
            self.types.extend([rc.row_type(rv.name)] * len(names))
            if len(names) == 1 and not getattr(rv, "shape", ()):
                self.extra.append((instances[rv.component], rc.variables[rv.name], col))
            else:
                self.arrays.append((instances[rv.component], rc.variables[rv.name], col, len(names)))
        # String columns are kept as Python lists beside the numeric block
        self.string_slots = [j for j, typ in enumerate(exchange.types) if typ == "String"]
        self.strings = {j: [] for j, typ in enumerate(self.types) if typ == "String"}
        self.count = [0]  # rows recorded (a list: the generated loop updates it)
        self.block = None
        self._marks = []  # RowMarks whose rows are still those of the block
        self._allocate(max(capacity, 1))

    def _allocate(self, rows):
        old = self.block
        self.block = np.zeros((rows, 1 + len(self.columns)))
        if old is not None:
            self.block[: len(old)] = old
        self.base = self.block.ctypes.data
        self.row_bytes = self.block.shape[1] * _DOUBLE
        self.capacity = rows

    def row_address(self, r):
        """The address of row r's first value (after its time)."""
        if r >= self.capacity:
            self._allocate(max(2 * self.capacity, r + 1))
        return self.base + r * self.row_bytes + _DOUBLE

    @property
    def needs_hook(self):
        """Whether each recorded row needs :meth:`record_extra` (extra or String columns)."""
        return bool(self.extra or self.arrays or self.string_slots)

    def record_extra(self, r, t):
        for inst, var, col in self.extra:
            value = inst.get_value(var, t)
            if var.type == "String":
                self._put_string(col, r, value)
            else:
                self.block[r, 1 + col] = to_slot(self.types[col], value)
        for inst, var, col, n in self.arrays:
            for k, value in enumerate(inst.get_values(var, n, t)):
                if var.type == "String":
                    self._put_string(col + k, r, value)
                else:
                    self.block[r, 1 + col + k] = to_slot(self.types[col + k], value)
        for j in self.string_slots:
            self._put_string(j, r, self.exchange.strings.get(j, ""))

    def _put_string(self, col, r, value):
        column = self.strings[col]
        column.extend([""] * (r + 1 - len(column)))
        column[r] = value

    def add_row(self, t, r=None):
        """Close row r (default: the next) at time t: its time, its extra variables."""
        r = self.count[0] if r is None else r
        self.row_address(r)
        self.record_extra(r, t)
        self.block[r, 0] = t
        self.count[0] = r + 1

    def add_from_scratch(self, t):
        """Record the exchange's scratch row (variable-step mode)."""
        r = self.count[0]
        ctypes.memmove(self.row_address(r), self.exchange.scratch_addr, self.width * _DOUBLE)
        self.add_row(t, r)

    def truncate(self, r):
        """Forget rows r and later (a failed exchange)."""
        self.count[0] = min(self.count[0], r)

    # -- marks: the rows of a saved state, kept through later restores ---------------------
    def mark(self):
        """The rows recorded so far, as a :class:`RowMark` for :meth:`restore`."""
        m = RowMark(self.count[0])
        self._marks.append(m)
        return m

    def restore(self, mark):
        """Make the rows of ``mark`` the recorded rows, exactly as they were when it was made,
        also after a restore of an earlier mark and other rows recorded since. The rows of
        every other mark that this (or the rows recorded next) would overwrite are copied
        out of the block first, so that each mark keeps its own timeline."""
        keep = mark.rows is None  # its rows are the block's first mark.n
        for m in self._marks:
            if m is not mark and m.rows is None and (not keep or m.n > mark.n):
                m.rows = self.block[: m.n].copy()
                m.strings = {j: list(col[: m.n]) for j, col in self.strings.items()}
        if not keep:
            if mark.n:
                self.row_address(mark.n - 1)  # room for them
            self.block[: mark.n] = mark.rows
            for j, col in mark.strings.items():
                self.strings[j] = list(col)
            mark.rows = mark.strings = None
        self.count[0] = mark.n

    def forget_marks(self):
        self._marks.clear()

    def values(self):
        n = self.count[0]
        if all(t in ("Real", "Float64") for t in self.types):
            dtype = np.dtype([("time", np.float64)] + [(c, np.float64) for c in self.columns])
            return self.block[:n].view(dtype).reshape(n)
        strings = {self.columns[j]: col[:n] + [""] * (n - len(col)) for j, col in self.strings.items()}
        return structured(self.block[:n, 0].copy(), self.columns, self.block[:n, 1:], self.types, strings)


class RowMark:
    """The first ``n`` rows of a timeline (:meth:`Recorder.mark`): in the recorder's block while
    no restore has overwritten them, else in ``rows`` and ``strings``, copied out just before."""

    def __init__(self, n):
        self.n = n
        self.rows = None
        self.strings = None
