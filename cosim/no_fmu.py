"""An SSD with no component (system connectors, parameter bindings, connections only), as
OMSimulator runs them: the result is time plus the values of the top system's connectors,
constant over the experiment's grid, in columns named ``system.connector`` (as OMSimulator names
them: the top system plays the part of a component).

A connector's value is the value bound to it (a parameter binding of its system, or
``simulate(parameters={"system.connector": value})`` for a connector of the top system), else the value
of the one connector connected to it, through the connection's unit conversion and
transformation. What cannot be given a value is a :class:`SystemDescriptionError` naming the
connector.
"""

import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .errors import SystemDescriptionError
from .results import Result, structured, write_csv
from .schedule import grid_steps, time_grid
from .system import Linear, Mapping, convert_value, number, unit_conversion

ROOT = "<root>"
# SSD connector types -> the result column's type (results.DTYPES)
_RESULT_TYPES = {
    "Real": "Real",
    "Float64": "Real",
    "Float32": "Real",
    "Integer": "Integer",
    "Int8": "Integer",
    "UInt8": "Integer",
    "Int16": "Integer",
    "UInt16": "Integer",
    "Int32": "Integer",
    "Boolean": "Boolean",
    "String": "String",
}


@dataclass
class SystemConnectors:
    """The connectors of an SSD that has no component: ``kinds`` maps a node (``<root>.k``,
    ``sub.k`` for a nested system) to ``(kind, type, unit)``, ``edges`` a node to
    ``[(node, Hop)]`` (its connections), ``values`` a node to ``((type, value, unit), where)``
    (its bound value), ``units`` the SSD's unit table; ``label`` names the file."""

    kinds: dict
    edges: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    label: str = ""


def _convert(value, typ, where, name):
    """``value`` (a bound or propagated value) as the column type ``typ``, by the rules start
    values of FMU variables follow (cosim.system: NaN and 32-bit overflow refused ...)."""
    return convert_value(SimpleNamespace(type=typ, name=name, declaredType=None), value, where)


def _column_type(node, decl, value, where):
    declared = decl[1] if decl else None
    typ = declared or (value[0] if value else None)
    if typ is None:
        raise SystemDescriptionError(
            where, "has no type and no value to take one from", "a typed connector (ssc:Real, ssc:Integer ...)"
        )
    if typ not in _RESULT_TYPES:
        article = "an" if typ[0] in "AEI" else "a"
        raise SystemDescriptionError(
            where,
            f"{article} {typ} connector of a system without components is not "
            "supported: the result holds Real, 32-bit Integer, Boolean and String values",
            "types " + ", ".join(_RESULT_TYPES),
        )
    return _RESULT_TYPES[typ]


def _apply(value, hop, src_unit, typ, units, where):
    """One connection's unit conversion and transformation, applied to ``value``."""
    t = hop.transformation
    if typ == "Real":
        if src_unit and hop.unit and not hop.suppress_unit_conversion:
            a, b = unit_conversion(src_unit, hop.unit, units, where)
            value = a * value + b
        if t is None:
            return value
        if not isinstance(t, Linear):
            raise SystemDescriptionError(
                where, f"a {t.kind} mapping on a Real connection", "ssc:LinearTransformation for Real"
            )
        return t.factor * value + t.offset
    if t is None:
        return value
    if not isinstance(t, Mapping) or t.kind != typ:
        raise SystemDescriptionError(
            where, f"a {type(t).__name__} transformation on a {typ} connection", f"ssc:{typ}MappingTransformation"
        )
    table = dict(t.entries)
    if value not in table:
        raise SystemDescriptionError(
            where, f"value {value!r} is not in the {typ} mapping", "sources: " + ", ".join(map(str, table))
        )
    return table[value]


def values(connectors, system_name, overrides=None):
    """``[(column, type, value)]`` of the top system's connectors, in declaration order; the
    column is ``system_name.connector``, and so are the keys of ``overrides``."""
    kinds, edges = connectors.kinds, connectors.edges
    bound = dict(connectors.values)
    roots = [n for n in kinds if n.startswith(ROOT + ".")]
    for name, value in (overrides or {}).items():
        node = f"{ROOT}.{name[len(system_name) + 1 :]}" if str(name).startswith(system_name + ".") else None
        if node not in kinds:
            raise SystemDescriptionError(
                f"parameter {name!r}",
                "names no connector of the top system",
                "connectors: " + ", ".join(f"{system_name}.{n[len(ROOT) + 1 :]}" for n in roots),
            )
        bound[node] = ((None, value, None), f"parameter {name!r}")
    feeders = {}
    for a, outs in edges.items():
        for b, hop in outs:
            feeders.setdefault(b, []).append((a, hop))
    evaluator = _Values(connectors, bound, feeders)
    rows = []
    for node in roots:
        name = node[len(ROOT) + 1 :]
        got = evaluator.value_of(node, frozenset())
        if got is None:
            raise SystemDescriptionError(
                evaluator.where_of(node),
                "has no value: no parameter binding and no connection feeds it",
                "bind a value to it in a ParameterSet of the system, give parameters={name: value}, or connect it",
            )
        rows.append((f"{system_name}.{name}", *got))
    return rows


class _Values:
    """The ``(type, value)`` of each connector (None: it has none): its bound value, or the
    value of the one connector that feeds it, transformed along the connection; memoized."""

    def __init__(self, connectors, bound, feeders):
        self.connectors = connectors
        self.kinds, self.label = connectors.kinds, connectors.label
        self.bound, self.feeders = bound, feeders
        self.cache = {}

    @staticmethod
    def short(node):
        return node[len(ROOT) + 1 :] if node.startswith(ROOT + ".") else node

    def where_of(self, node):
        return f"{self.label}: connector {self.short(node)}"

    def value_of(self, node, seen):
        if node in self.cache:
            return self.cache[node]
        where = self.where_of(node)
        if node in self.bound and node in self.feeders:
            raise SystemDescriptionError(
                where,
                f"has a bound value and is fed by "
                f"{self.short(self.feeders[node][0][0])}: one "
                "of the two would be ignored",
                "bind the connector that feeds it, or remove the connection",
            )
        if node in self.bound:
            out = self._bound_value(node, where)
        else:
            src = self.feeders.get(node, [])
            if not src:
                self.cache[node] = None
                return None
            out = self._fed_value(node, src, seen, where)
        self.cache[node] = out
        return out

    def _bound_value(self, node, where):
        """A bound connector: its value in its type (Real: converted to the connector's unit)."""
        decl = self.kinds.get(node)
        (vtyp, v, unit), vwhere = self.bound[node]
        typ = _column_type(node, decl, (vtyp, v, unit) if vtyp else None, where)
        if typ == "Real" and unit and decl and decl[2]:
            a, b = unit_conversion(unit, decl[2], self.connectors.units, vwhere)
            v = a * _convert(v, typ, vwhere, self.short(node)) + b
        return (typ, _convert(v, typ, vwhere, self.short(node)))

    def _fed_value(self, node, src, seen, where):
        """A connector fed by a connection: its one source's value, transformed."""
        if len(src) > 1:
            raise SystemDescriptionError(where, "is fed by more than one connection", "one source per connector")
        if node in seen:
            raise SystemDescriptionError(where, "connections through system connectors form a cycle")
        a, hop = src[0]
        got = self.value_of(a, seen | {node})
        if got is None:
            raise SystemDescriptionError(
                where,
                f"is fed by {self.where_of(a).split(': ', 1)[1]}, which has "
                "no value (no parameter binding and no connection feeds it)",
            )
        typ = _column_type(node, self.kinds.get(node), got, where)
        src_unit = (self.kinds.get(a) or (None, None, None))[2]
        return (
            typ,
            _convert(_apply(got[1], hop, src_unit, typ, self.connectors.units, where), typ, where, self.short(node)),
        )


def simulate(system, run, algorithm, *, output_file=None, progress=None):
    """The result of a system without components (see the module's docstring) with the settings
    ``run`` (:class:`cosim.RunSettings`) and ``algorithm`` (:class:`cosim.FixedStep`, a
    VariableStep is refused): one row per communication point of the experiment (every
    ``output_interval``), each holding the same connector values. The algorithm's settings
    (method, tolerances, loops) and the finiteness check concern FMUs: there is nothing here
    they apply to."""
    connectors = _check_simulable(system, algorithm)
    t0, t1, h = _experiment(system, run.start_time, run.stop_time, run.step_size)
    every = _output_every(run.output_interval, h)
    wall = _time.perf_counter()
    rows = _recorded_values(connectors, system.name, run)
    names = [n for n, _, _ in rows]
    n = grid_steps(t0, t1, h)
    _check_budget(n, every, len(names), h, t0, t1, run.max_memory)
    out = _constant_table(rows, names, time_grid(t0, t1, h), every, n)
    stats = {"steps": n, "rejected": 0, "do_step_calls": 0, "wall_time": _time.perf_counter() - wall}
    settings = {
        "start_time": t0,
        "stop_time": t1,
        "step_size": h,
        "method": None,
        "output_interval": h * every,
        "variable_step": False,
    }
    if progress:
        progress(t1, t1)
    result = Result(
        out,
        "complete",
        f"no components: {len(names)} connector values of system {system.name!r} from {t0!r} to {t1!r} in {n} steps",
        stats,
        settings,
    )
    if output_file is not None:
        write_csv(output_file, result.values)
    return result


def _check_simulable(system, algorithm):
    """The system's connectors, when it has connectors of its own and ``algorithm`` is no
    variable step; else the :class:`SystemDescriptionError` saying so."""
    where = f"system {system.name!r}"
    if system.source is not None:
        where = f"{Path(system.source).name}: {where}"
    connectors = getattr(system, "system_connectors", None)
    if connectors is None or not any(n.startswith(ROOT + ".") for n in connectors.kinds):
        raise SystemDescriptionError(
            where,
            "has no components and no connectors of its own: nothing to simulate",
            "components (FMUs), or system connectors with values",
        )
    if algorithm.variable_step:
        raise SystemDescriptionError(
            "variable_step",
            "a system without components has nothing to step and no error to control",
            "variable_step=False",
        )
    return connectors


def _recorded_values(connectors, system_name, run):
    """The connectors' ``(name, type, value)`` rows (see :func:`values`), every name in
    ``run.record`` among them."""
    rows = values(connectors, system_name, run.parameters)
    names = [n for n, _, _ in rows]
    for r in run.record:
        if r not in names:
            raise SystemDescriptionError(
                f"recorded variable {r!r}", "is no connector of the top system", "connectors: " + ", ".join(names)
            )
    return rows


def _constant_table(rows, names, grid, every, n):
    """The result's structured array: the rows' values at every ``every``-th point of ``grid``
    (and its last, the ``n``-th)."""
    time = np.array([t for k, t in enumerate(grid) if k % every == 0 or k == n])
    data = (
        np.array([[v if t != "String" else 0.0 for _, t, v in rows]] * len(time), dtype=float)
        if rows
        else np.empty((len(time), 0))
    )
    strings = {name: [v] * len(time) for name, t, v in rows if t == "String"}
    return structured(time, names, data, [t for _, t, _ in rows], strings)


def _experiment(system, start_time, stop_time, step_size):
    """``(t0, t1, h)``: the caller's settings, else the system's; all needed, finite, in order."""
    t0 = number("start_time", system.start_time if start_time is None else start_time, "experiment")
    t1 = system.stop_time if stop_time is None else stop_time
    if t1 is None:
        raise SystemDescriptionError(
            "experiment", "no stop time: give stop_time= or a DefaultExperiment stopTime in the system description"
        )
    t1 = number("stop_time", t1, "experiment")
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise SystemDescriptionError("experiment", f"stop time {t1!r} must be finite and after the start time {t0!r}")
    h = system.step_size if step_size is None else step_size
    if h is None:
        raise SystemDescriptionError("experiment", "no step size: give step_size=")
    h = number("step_size", h, "experiment")
    if not (math.isfinite(h) and h > 0.0):
        raise SystemDescriptionError("experiment", f"step size {h!r} must be finite and > 0")
    return t0, t1, h


def _output_every(output_interval, h):
    """Every how many steps a row is kept: ``output_interval``, a multiple of ``h`` (default 1)."""
    every = 1
    if output_interval is not None:
        if not (isinstance(output_interval, (int, float)) and output_interval > 0):
            raise SystemDescriptionError("output_interval", f"{output_interval!r} must be > 0")
        every = round(output_interval / h)
        if every < 1 or abs(every * h - output_interval) > 1e-9 * output_interval:
            raise SystemDescriptionError(
                "output_interval", f"{output_interval!r} is not a multiple of the step size {h!r}"
            )
    return every


def _check_budget(n, every, columns, h, t0, t1, max_memory):
    """Refuse a result of ``n`` steps (a row every ``every``) of ``columns`` values over ``max_memory``."""
    kept = n // every + 2 if math.isfinite(n) else math.inf
    need = kept * (columns + 1) * 8
    if not need <= max_memory:
        raise SystemDescriptionError(
            "experiment",
            f"{n} steps of {h!r} from {t0!r} to {t1!r}, {kept} rows of "
            f"{columns} values need about {need / 2**20:.0f} MiB, over the budget "
            f"of {max_memory / 2**20:.0f} MiB",
            "a larger step_size or output_interval, or max_memory=",
        )
