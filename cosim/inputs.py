"""Input signals: a table of times and values for unconnected inputs, as fmpy's ``input=``.

The semantics are those of fmpy's ``Input`` class (fmpy/simulation.py) for co-simulation,
and its interpolation is fmpy's own (``Input.interpolate``), evaluated at every
communication point ``t`` before the exchange at ``t`` (``after_event=True`` as fmpy's
co-simulation loop; during initialization ``after_event=False`` as fmpy):

* continuous Real inputs (variability not discrete/tunable) are interpolated linearly;
  a time given twice is a step, the later value from that time on;
* Integer, Enumeration, Boolean and discrete Real inputs (and tunable parameters) hold the
  value of the last row at or before ``t``;
* before the first row the first value, after the last the last.

The value applied at ``t`` is the one the FMU sees in the step from ``t``. fmpy records
outputs at the end of a step before it applies the next input, so a Feedthrough FMU's output
at ``t_{k+1}`` in fmpy is the input at ``t_k``; here the row at ``t`` holds the values in
effect from ``t`` on (the input at ``t``).

Column names are resolved by the functions in :data:`RESOLVERS`, in order, each
``resolver(resolved_system, name) -> (component, variable) or None``; the first is
``component.variable``, then a single FMU's plain names.
"""

import ctypes
import math

import numpy as np

from .errors import Status, SystemDescriptionError
from .fmitypes import FLOAT_TYPES, RANGES, is_fmi3, row_type
from .system import split_path


def component_variable(resolved, name):
    """``component.variable`` (the longest component name prefix wins) of a system."""
    if "." not in name or resolved.single:
        return None
    try:
        comp, var = split_path(name, f"input column {name!r}", resolved.components)
    except SystemDescriptionError:
        return None
    rc = resolved.components.get(comp)
    if rc is None or var not in rc.variables:
        return None
    return comp, var


def plain_name(resolved, name):
    """A single FMU's variable by its plain name (``cosim.single_fmu``)."""
    if not resolved.single:
        return None
    comp = next(iter(resolved.components))
    return (comp, name) if name in resolved.components[comp].variables else None


RESOLVERS = [component_variable, plain_name]


def resolve_column(resolved, name):
    for resolver in RESOLVERS:
        found = resolver(resolved, name)
        if found is not None:
            return found
    return None


_CTYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Enumeration": ctypes.c_int, "Boolean": ctypes.c_int}
# FMI 3.0: the numeric types and Boolean (an Enumeration is set as Int64)
_TYPES3 = (
    "Float64",
    "Float32",
    "Int8",
    "UInt8",
    "Int16",
    "UInt16",
    "Int32",
    "UInt32",
    "Int64",
    "UInt64",
    "Boolean",
    "Enumeration",
)


def _settable(md, var):
    """The row type an input table sets ``var`` as, or None."""
    if is_fmi3(md):
        return row_type(md, var) if var.type in _TYPES3 else None
    return var.type if var.type in _CTYPES else None


def _field_names(signals):
    """The field names of an input table: a 1-d structured array, a time field and at least
    one input, and at least one row."""
    names = getattr(getattr(signals, "dtype", None), "names", None)
    if not isinstance(signals, np.ndarray) or not names or len(names) < 2 or signals.ndim != 1:
        raise SystemDescriptionError(
            "input",
            "is not a structured array with a time field and one field per input",
            "e.g. np.array([(0.0, 1.0)], dtype=[('time', float), ('comp.u', float)])",
        )
    if len(signals) == 0:
        raise SystemDescriptionError("input", "has no rows")
    return names


def _check_times(signals, tname):
    """The time column as float64: finite, not decreasing."""
    try:
        t = np.asarray(signals[tname], dtype=np.float64)
    except (TypeError, ValueError):
        raise SystemDescriptionError(f"input column {tname!r}", "is not numeric") from None
    for i, x in enumerate(t):
        if not math.isfinite(x):
            raise SystemDescriptionError(f"input column {tname!r}", f"row {i}: time {x!r} is not finite")
        if i and x < t[i - 1]:
            raise SystemDescriptionError(
                f"input column {tname!r}",
                f"row {i}: time {x!r} is before the time {t[i - 1]!r} of row {i - 1}",
                "times must not decrease",
            )
    return t


def _check_column(col, what, typ, path, var):
    """A column's values: numeric, finite, and for integer types whole numbers in range."""
    if col.ndim != 1 or col.dtype.kind not in "biuf":
        raise SystemDescriptionError(what, f"is not a numeric column ({col.dtype})")
    for i, x in enumerate(col.tolist()):
        if not math.isfinite(x):
            raise SystemDescriptionError(what, f"row {i}: {x!r} is not finite")
        if typ in RANGES and not (x == int(x) and RANGES[typ][0] <= x <= RANGES[typ][1]):
            raise SystemDescriptionError(
                what,
                f"row {i}: {x!r} is not a value of {path} ({var.type})",
                f"whole numbers from {RANGES[typ][0]} to {RANGES[typ][1]}",
            )


def _events(t, groups, signals):
    """The times of events, as fmpy's Input.findEvents: a time given twice, and the rows
    where a discrete input changes (variable-step mode lands its steps on them); sorted."""
    events = set(t[:-1][np.diff(t) == 0].tolist()) if len(t) > 1 else set()
    for (comp, typ, continuous, _), members in groups.items():
        if not continuous and len(t) > 1:
            for _, n in members:
                events.update(t[np.flatnonzero(np.diff(np.asarray(signals[n], dtype=float))) + 1].tolist())
    return sorted(events)


def _group(key, members, signals):
    """One group of :attr:`InputTable.groups`: ``[comp, typ, continuous, fmi3, table, vrs, n,
    label]``. As fmpy: the table in the setter's C type (float64, or int for Integer/Boolean;
    FMI 3.0 integers as Python ints of any width)."""
    comp, typ, continuous, fmi3 = key
    table = np.asarray(
        np.stack([signals[n] for _, n in members]),
        dtype=np.float64 if typ in FLOAT_TYPES else (object if fmi3 else np.intc),
    )
    if fmi3 and typ not in FLOAT_TYPES:
        table = np.vectorize(int, otypes=[object])(table)
    vrs = (ctypes.c_uint * len(members))(*[v.valueReference for v, _ in members])
    return [comp, typ, continuous, fmi3, table, vrs, len(members), ", ".join(n for _, n in members)]


class InputTable:
    """A checked input table (every problem a :class:`SystemDescriptionError` naming the
    column and the row, before any FMU is instantiated), bound to the instances by
    :meth:`bind`; :meth:`apply` sets the values at time t (an exchange op)."""

    def __init__(self, resolved, signals):
        names = _field_names(signals)
        t = _check_times(signals, names[0])
        connected = {(b.component, b.name) for _, b in resolved.connections}
        self.t = t
        self.targets = {}
        groups = {}  # (component, type, continuous) -> [(var, column)]
        for name in names[1:]:
            comp, vname, var, md, typ = self._target(resolved, name, connected)
            _check_column(signals[name], f"input column {name!r}", typ, f"{comp}.{vname}", var)
            self.targets[(comp, vname)] = name
            continuous = typ in FLOAT_TYPES and var.variability not in ("discrete", "tunable")
            groups.setdefault((comp, typ, continuous, is_fmi3(md)), []).append((var, name))
        self.events = _events(t, groups, signals)
        self.groups = [_group(key, members, signals) for key, members in groups.items()]
        self._set = []
        self.initializing = True

    def _target(self, resolved, name, connected):
        """``(component, variable name, ModelVariable, model description, row type)`` of the
        variable a column sets: an unconnected input or a tunable parameter, one column each."""
        found = resolve_column(resolved, name)
        what = f"input column {name!r}"
        if found is None:
            raise SystemDescriptionError(
                what,
                "names no variable of the system",
                "a single FMU's input by name, or an unconnected input of a system as 'component.variable'",
            )
        comp, vname = found
        var = resolved.components[comp].variables[vname]
        if var.causality != "input" and var.variability != "tunable":
            raise SystemDescriptionError(
                what,
                f"{comp}.{vname} is a {var.variability} {var.causality}, not an input",
                "an unconnected input or a tunable parameter",
            )
        if (comp, vname) in connected:
            raise SystemDescriptionError(
                what, f"input {comp}.{vname} is connected (the exchange sets it)", "only unconnected inputs"
            )
        if (comp, vname) in self.targets:
            raise SystemDescriptionError(what, f"{comp}.{vname} has another column, {self.targets[(comp, vname)]!r}")
        md = resolved.components[comp].model_description
        typ = _settable(md, var)
        if typ is None:
            raise SystemDescriptionError(
                what, f"{comp}.{vname} is a {var.type}, which input tables do not set", "numeric and Boolean inputs"
            )
        return comp, vname, var, md, typ

    def next_event(self, t):
        """The first event time after t (not within 1e-9 relative of it), or None."""
        for e in self.events:
            if e > t and not math.isclose(e, t):
                return e
        return None

    def bind(self, instances):
        """The raw setters of the instances (after they are instantiated)."""
        self._set = []
        for comp, typ, continuous, fmi3, table, vrs, n, label in self.groups:
            inst = instances[comp]
            fn, ctype, function = inst.typed_raw(typ, "set")
            self._set.append((fn, inst, continuous, table, vrs, (ctype * n)(), label, function))

    def values_at(self, time, table, continuous, after_event=True):
        """The values of one group at ``time``, by fmpy's ``Input.interpolate``."""
        from fmpy.simulation import Input

        if self.t.size < 2:
            return table[:, 0]
        return Input.interpolate(time=time, t=self.t, table=table, discrete=not continuous, after_event=after_event)[0]

    def apply(self, row, t):
        """Set every input of the table at time t (an exchange op: ``op(row, t)``)."""
        after = not self.initializing
        self.initializing = False
        for fn, inst, continuous, table, vrs, buf, label, function in self._set:
            buf[:] = self.values_at(t, table, continuous, after).tolist()
            status = fn(inst.handle, vrs, len(vrs), buf)
            if status > Status.WARNING:
                inst.fail(function, status, t, f"setting the input {label}")


def read_input_file(path):
    """The table of an input CSV file in fmpy's format (a header with the names, the first
    column the time; read by ``fmpy.util.read_csv``). A file that cannot be read is a
    :class:`SystemDescriptionError` naming it (and the row and column of a bad cell)."""
    from fmpy.util import read_csv

    what = f"input file {str(path)!r}"
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as exc:
        raise SystemDescriptionError(what, f"cannot be read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise SystemDescriptionError(
            what, f"is not UTF-8 text (byte {exc.start}: {exc.reason})", "a CSV file in UTF-8"
        ) from None
    if len(lines) < 2:
        raise SystemDescriptionError(what, "has no rows", "a header line with the names, then one row per time")
    names = [n.strip().strip('"') for n in lines[0].split(",")]
    for i, line in enumerate(lines[1:]):
        cells = line.split(",")
        if len(cells) != len(names):
            raise SystemDescriptionError(what, f"row {i}: {len(cells)} values for {len(names)} columns")
        for name, cell in zip(names, cells):
            try:
                float(cell)
            except ValueError:
                raise SystemDescriptionError(
                    f"input column {name!r}", f"row {i}: {cell.strip()!r} is not a number (in {path})"
                ) from None
    try:
        return read_csv(path)
    except (ValueError, IndexError, TypeError) as exc:
        raise SystemDescriptionError(what, f"cannot be read: {exc}") from None


__all__ = ["InputTable", "read_input_file", "RESOLVERS", "component_variable", "resolve_column"]
