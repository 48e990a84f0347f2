"""Recording: the rows of a run (``time`` + the exchange's row layout + extra variables).

In the fixed-step loop the exchange writes straight into these rows (zero copy); String
values and variables recorded beside the connected outputs are added per row by
:meth:`Recorder.record_extra`. :meth:`Recorder.values` gives the structured array of
:mod:`cosim.results`.
"""
import ctypes

import numpy as np

from .results import structured

_DOUBLE = ctypes.sizeof(ctypes.c_double)


class Recorder:
    """The recorded rows: ``time`` plus the exchange's row layout plus extra variables."""

    def __init__(self, exchange, extra, instances, resolved, capacity):
        self.exchange = exchange
        self.width = exchange.width
        self.columns = list(exchange.columns)
        self.types = list(exchange.types)
        self.extra = []
        for j, rv in enumerate(extra):
            self.columns.append(rv.path)
            self.types.append(rv.type)
            self.extra.append((instances[rv.component],
                               resolved.components[rv.component].variables[rv.name], self.width + j))
        # String columns are kept as Python lists beside the numeric block
        self.string_slots = [j for j, typ in enumerate(exchange.types) if typ == "String"]
        self.strings = {j: [] for j, typ in enumerate(self.types) if typ == "String"}
        self.times = []
        self.data = None
        self._allocate(max(capacity, 1))

    def _allocate(self, rows):
        old = self.data
        self.data = np.zeros((rows, max(len(self.columns), 1)))
        if old is not None:
            self.data[: len(old)] = old
        self.base = self.data.ctypes.data
        self.row_bytes = self.data.shape[1] * _DOUBLE
        self.capacity = rows

    def row_address(self, r):
        if r >= self.capacity:
            self._allocate(max(2 * self.capacity, r + 1))
        return self.base + r * self.row_bytes

    @property
    def needs_hook(self):
        """Whether each recorded row needs :meth:`record_extra` (extra or String columns)."""
        return bool(self.extra or self.string_slots)

    def record_extra(self, r, t):
        for inst, var, col in self.extra:
            value = inst.get_value(var, t)
            if var.type == "String":
                self._put_string(col, r, value)
            else:
                self.data[r, col] = float(value)
        for j in self.string_slots:
            self._put_string(j, r, self.exchange.strings.get(j, ""))

    def _put_string(self, col, r, value):
        column = self.strings[col]
        column.extend([""] * (r + 1 - len(column)))
        column[r] = value

    def add_from_scratch(self, t):
        """Record the exchange's scratch row (variable-step mode)."""
        r = len(self.times)
        ctypes.memmove(self.row_address(r), self.exchange.scratch_addr, self.width * _DOUBLE)
        self.record_extra(r, t)
        self.times.append(t)

    def values(self):
        n = len(self.times)
        strings = {self.columns[j]: col[:n] + [""] * (n - len(col)) for j, col in self.strings.items()}
        return structured(np.array(self.times, dtype=float), self.columns, self.data[:n, : len(self.columns)],
                          self.types, strings)


