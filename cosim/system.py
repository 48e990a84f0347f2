"""The system description: components (FMUs), connections and parameter values, as data.

Names follow python-control's style: a variable of a component is ``"component.variable"``.
:func:`check` resolves a :class:`System` against the FMUs' model descriptions and reports
every problem as a :class:`SystemDescriptionError` naming the element, before any FMU is
instantiated.
"""

import math
import os
import warnings
from collections import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from . import files, fmitypes
from .arguments import check_path, refuse, show
from .errors import InvalidValueError, SystemDescriptionError
from .settings import ISOLATIONS

SETTABLE_CAUSALITIES = ("parameter", "input")


INT32 = fmitypes.RANGES["Integer"]  # an FMI 2.0 Integer is a 32-bit int
# an SSD connector's type (SSP 1.0, or SSP 2.0's names) -> the FMI 2.0 type it declares


@dataclass(frozen=True)
class Linear:
    """``target = factor*source + offset`` (SSP ``ssc:LinearTransformation``; Real only). Unit
    conversion, when the two ends have different units, is applied to the source first."""

    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Mapping:
    """A value table (SSP ``ssc:BooleanMappingTransformation``, ``IntegerMappingTransformation``,
    ``EnumerationMappingTransformation``): ``kind`` is "Boolean", "Integer" or "Enumeration"
    and ``entries`` are ``(source, target)`` pairs (enumeration item *names* for
    Enumeration). A source value that is not in the table is an error at run time."""

    kind: str
    entries: tuple = ()


@dataclass(frozen=True, slots=True)
class ResolvedLinear:
    """A resolved Real connection's op: ``value_in = factor*value_out + offset``, the unit
    conversions and linear transformations along the connection's path composed into one."""

    factor: float
    offset: float


@dataclass(frozen=True, slots=True)
class ResolvedMapping:
    """A resolved Boolean/Integer/Enumeration connection's op: ``table`` maps each source value
    (as the row holds it: a float for Boolean, an int otherwise) to the value the input gets."""

    table: dict


SI_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")  # the exponents of a Unit, in order


@dataclass(frozen=True)
class Unit:
    """A unit as SSP's ``ssc:Unit`` / FMI's ``BaseUnit``: SI base exponents (kg, m, s, A, K, mol,
    cd, rad) and ``value_in_base = factor*value + offset``."""

    name: str
    exponents: tuple = (0,) * 8
    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Hop:
    """One connection of a path through system connectors (nested systems): the unit declared
    at the connector it reaches (None: not declared), its transformation and its
    ``suppressUnitConversion``."""

    unit: str | None = None
    transformation: "Linear | Mapping | None" = None
    suppress_unit_conversion: bool = False


@dataclass
class Component:
    """One FMU instance: its name, its ``.fmu`` file and its parameter values.

    ``connectors`` (from an SSD) maps a connector name to ``(kind, type, unit)``;
    ``parameter_units`` maps a parameter name to the unit its bound value is given in
    (converted to the variable's unit when both are known)."""

    name: str
    fmu: str | os.PathLike[str]
    parameters: dict[str, Any] = field(default_factory=dict)
    connectors: dict[str, tuple[str, str | None, str | None]] = field(default_factory=dict)
    parameter_units: dict[str, str] = field(default_factory=dict)
    bound: set[str] = field(default_factory=set)  # names bound by an SSD: ignored (with a warning)
    # when the FMU has no such variable, as SSP says
    implementation: str | None = None  # SSP's: "CoSimulation", "ModelExchange", "any" (None:
    # co-simulation when the FMU has it, else Model Exchange)
    isolation: str | None = None  # "process": the FMU in a process of its own (cosim.isolation)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class Connection:
    """``start`` (an output, ``"component.variable"``) feeds ``end`` (an input), optionally
    through a :class:`Linear` or :class:`Mapping` transformation. Different units of the two
    ends (from the FMUs or declared in the SSD) are converted unless
    ``suppress_unit_conversion``. ``hops`` describes a path through system connectors
    (flattened nested systems) and then replaces ``transformation``."""

    start: str
    end: str
    transformation: "Linear | Mapping | None" = None
    suppress_unit_conversion: bool = False
    start_unit: str | None = None
    hops: tuple[Hop, ...] | None = None

    def __post_init__(self) -> None:
        check_fields(self)

    def path(self) -> tuple[Hop, ...]:
        """The hops from ``start`` to ``end``: ``hops``, or the connection itself as one."""
        if self.hops is not None:
            return self.hops
        return (Hop(None, self.transformation, self.suppress_unit_conversion),)


@dataclass
class System:
    """A co-simulation system: components, connections and a default experiment."""

    components: list[Component]
    connections: list[Connection] = field(default_factory=list)
    name: str = "System"
    start_time: float = 0.0
    stop_time: float | None = None
    step_size: float | None = None
    source: Path | None = None
    units: dict[str, "Unit"] = field(default_factory=dict)  # name -> Unit (an SSD's ssd:Units)
    warnings: list[str] = field(default_factory=list)  # what a reader passed over, and why
    system_connectors: object = None  # cosim.no_fmu.SystemConnectors of an SSD without components
    _cleanup: Callable[[], None] | None = field(default=None, repr=False, compare=False)
    tolerance: float | None = None  # fmi2SetupExperiment's tolerance, if any
    single: object = None  # a single FMU (cosim.single_fmu.SingleFMU): plain variable names,
    # its default outputs recorded, fmpy's experiment defaults
    archive_limits: "files.ArchiveLimits | None" = None  # what its FMUs are read within (None: the defaults)

    def __post_init__(self) -> None:
        check_fields(self)

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise SystemDescriptionError(
            f"component {name!r}", "is not in the system", "components: " + ", ".join(c.name for c in self.components)
        )

    def close(self) -> None:
        """Remove the temporary folder an ``.ssp`` archive was extracted into, if any."""
        if self._cleanup is not None:
            self._cleanup()
            self._cleanup = None

    def __enter__(self) -> "System":
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


@dataclass
class ResolvedVariable:
    component: str
    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    shape: tuple = ()  # an FMI 3.0 array (recorded only): its dimensions
    plain: bool = False  # a single FMU's variable: named without its component

    @property
    def path(self):
        return self.name if self.plain else f"{self.component}.{self.name}"

    @property
    def columns(self):
        """The result columns: the path; for an array one per element, row-major, 1-based:
        ``comp.y[1]``, ``comp.y[2]`` ...; ``comp.A[1,1]``, ``comp.A[1,2]`` ..."""
        if not self.shape:
            return [self.path]
        import itertools

        return [
            f"{self.path}[{','.join(str(i + 1) for i in idx)}]"
            for idx in itertools.product(*(range(n) for n in self.shape))
        ]


@dataclass
class ResolvedComponent:
    name: str
    fmu: Path
    model_description: object
    variables: dict  # name -> fmpy ModelVariable
    inputs: list  # names of inputs
    outputs: dict  # output name -> set of input names it depends on
    start_values: list  # [(ModelVariable, value)] in order of application
    row_types: dict = field(default_factory=dict)  # name -> row type (cosim.fmitypes)
    implementation: str = "CoSimulation"  # how it runs: "CoSimulation" or "ModelExchange"
    isolation: str | None = None  # where: None (in the master's process) or "process"

    @property
    def fmi_version(self):
        return str(self.model_description.fmiVersion)

    def row_type(self, name):
        """The type a variable's values have in the exchange and the result (its FMI type;
        "Int64" for an FMI 3.0 Enumeration)."""
        return self.row_types.get(name) or fmitypes.row_type(self.model_description, self.variables[name])


@dataclass
class ResolvedSystem:
    components: dict  # name -> ResolvedComponent (system order)
    connections: list  # [(start ResolvedVariable, end ResolvedVariable)]
    record: list  # [ResolvedVariable] recorded beside connected outputs
    start_time: float
    stop_time: float
    step_size: float
    transforms: dict = field(default_factory=dict)  # (comp, input) -> ResolvedLinear | ResolvedMapping
    warnings: list = field(default_factory=list)
    tolerance: float | None = None
    single: bool = False  # a single FMU: its variables go by plain names


def split_path(path, what, components=None):
    """``(component, variable)`` of a ``"component.variable"`` name. Component names may hold
    dots (``sub.comp`` of a flattened nested system): with ``components`` given, the longest
    component name that prefixes ``path`` wins (variable names may hold dots too)."""
    if not isinstance(path, str) or "." not in path or path.startswith(".") or path.endswith("."):
        raise SystemDescriptionError(what, f"{path!r} is not a 'component.variable' name")
    if components:
        best = max((c for c in components if path.startswith(c + ".")), key=len, default=None)
        if best is not None:
            return best, path[len(best) + 1 :]
    comp, var = path.split(".", 1)
    return comp, var


def _unit_table(system, mds):
    """Unit definitions by name: the SSD's ``ssd:Units`` first, then the FMUs' UnitDefinitions."""
    table = dict(system.units or {})
    for md in mds:
        for u in getattr(md, "unitDefinitions", None) or ():
            if u.name in table:
                continue
            b = u.baseUnit
            if b is None:
                table[u.name] = Unit(u.name)
            else:
                table[u.name] = Unit(
                    u.name,
                    tuple(int(getattr(b, k) or 0) for k in SI_BASE),
                    float(b.factor if b.factor is not None else 1.0),
                    float(b.offset if b.offset is not None else 0.0),
                )
    return table


def variable_unit(var):
    """The unit of an FMU variable (its own, else its declared type's), or None."""
    if getattr(var, "unit", None):
        return var.unit
    dt = getattr(var, "declaredType", None)
    return getattr(dt, "unit", None) or None


def unit_conversion(src, dst, table, what):
    """``(a, b)`` with ``value_in_dst = a*value_in_src + b``; (1, 0) when either unit is unknown
    or they are the same. Different units need both definitions and the same base unit."""
    if not src or not dst or src == dst:
        return 1.0, 0.0
    missing = [u for u in (src, dst) if u not in table]
    if missing:
        raise SystemDescriptionError(
            what,
            f"cannot convert {src!r} to {dst!r}: unit {missing[0]!r} is not defined",
            "define it in ssd:Units or the FMU's UnitDefinitions, or set suppressUnitConversion",
        )
    a, b = table[src], table[dst]
    if a.exponents != b.exponents:
        dims = [" ".join(f"{n}^{e}" for n, e in zip(SI_BASE, u.exponents) if e) or "1" for u in (a, b)]
        raise SystemDescriptionError(
            what, f"incompatible units {src!r} ({dims[0]}) and {dst!r} ({dims[1]})", "units of the same base unit"
        )
    # base = f_a*x + o_a = f_b*y + o_b  ->  y = (f_a/f_b) x + (o_a - o_b)/f_b
    return a.factor / b.factor, (a.offset - b.offset) / b.factor


def _enum_items(var):
    dt = getattr(var, "declaredType", None)
    return {it.name: int(it.value) for it in (getattr(dt, "items", None) or ())}


def resolve_transform(conn, a_var, b_var, a_unit, b_unit, table, what, a_md=None, b_md=None):
    """The op of one connection: None (plain copy), a :class:`ResolvedLinear` for Real, or a
    :class:`ResolvedMapping` for Boolean/Integer/Enumeration values."""
    typ = a_var.type
    hops = conn.path()
    if typ in fmitypes.FLOAT_TYPES:
        return _linear_transform(hops, typ, a_unit, b_unit, table, what)
    ts = [h.transformation for h in hops if h.transformation is not None]
    if not ts:
        return None
    if len(ts) > 1:
        raise SystemDescriptionError(
            what,
            "more than one mapping along a path through system connectors",
            "at most one mapping per connected pair",
        )
    t = ts[0]
    kind = _mapping_kind(t, typ, what, a_md, b_md)
    if typ == "Enumeration":
        return ResolvedMapping(_enumeration_map(t, a_var, b_var, what))
    if kind == "Integer":
        lo, hi = fmitypes.RANGES.get(typ, INT32)
        for s, d in t.entries:
            for v in (s, d):
                if not (isinstance(v, int) and lo <= v <= hi):
                    raise SystemDescriptionError(what, f"integer mapping value {v!r}", f"{typ}: {lo} .. {hi}")
        return ResolvedMapping({int(s): int(d) for s, d in t.entries})
    return ResolvedMapping({float(bool(s)): float(bool(d)) for s, d in t.entries})


def _linear_transform(hops, typ, a_unit, b_unit, table, what):
    """A float connection's op: the unit conversions and linear transformations along its hops
    composed into one :class:`ResolvedLinear`, or None for the identity."""
    fa, fb = 1.0, 0.0  # y = fa*x + fb
    unit = a_unit
    for k, hop in enumerate(hops):
        last = k == len(hops) - 1
        target_unit = b_unit if last else hop.unit
        if target_unit and unit and not hop.suppress_unit_conversion:
            ca, cb = unit_conversion(unit, target_unit, table, what)
            fa, fb = ca * fa, ca * fb + cb
        if target_unit:
            unit = target_unit
        t = hop.transformation
        if t is None:
            continue
        if not isinstance(t, Linear):
            raise SystemDescriptionError(
                what,
                f"a {type(t).__name__} ({getattr(t, 'kind', '')}) transformation on a {typ} connection",
                f"ssc:LinearTransformation for {typ}",
            )
        f, o = float(t.factor), float(t.offset)
        if not (math.isfinite(f) and math.isfinite(o)):
            raise SystemDescriptionError(what, f"linear transformation factor {f!r}, offset {o!r}", "finite numbers")
        fa, fb = f * fa, f * fb + o
    return None if (fa, fb) == (1.0, 0.0) else ResolvedLinear(fa, fb)


def _mapping_kind(t, typ, what, a_md, b_md):
    """The kind of mapping a ``typ`` connection takes (FMI 3.0 Int8..UInt32: "Integer"); refuses
    another transformation, and mappings on FMI 3.0 Boolean/Enumeration connections."""
    if fmitypes.is_fmi3(a_md) or fmitypes.is_fmi3(b_md):
        if typ in fmitypes.BIT_TYPES or typ == "Enumeration":
            raise SystemDescriptionError(
                what,
                f"a {type(t).__name__} transformation on an FMI 3.0 {typ} connection is not supported",
                "a plain connection",
            )
        kind = "Integer" if typ in fmitypes.RANGES else typ  # Int8..UInt32: an integer mapping
    else:
        kind = typ
    if not isinstance(t, Mapping) or t.kind != kind:
        raise SystemDescriptionError(
            what,
            f"a {type(t).__name__} {getattr(t, 'kind', '')} transformation on a {typ} connection",
            f"ssc:{kind}MappingTransformation",
        )
    return kind


def _enumeration_map(t, a_var, b_var, what):
    """``{source value: target value}`` of an enumeration mapping by item names."""
    src_items, dst_items = _enum_items(a_var), _enum_items(b_var)
    table_ = {}
    for s, d in t.entries:
        if s not in src_items or d not in dst_items:
            bad, items = (s, src_items) if s not in src_items else (d, dst_items)
            raise SystemDescriptionError(what, f"enumeration mapping names item {bad!r}", "items: " + ", ".join(items))
        table_[src_items[s]] = dst_items[d]
    return table_


def _dependencies(md):
    """Output name -> set of input names, from ModelStructure (all inputs when not given)."""
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    deps = {}
    for unknown in md.outputs:
        d = unknown.dependencies  # None: attribute absent, depends on all inputs
        deps[unknown.variable.name] = inputs if d is None else {v.name for v in d if v.causality == "input"}
    for v in md.modelVariables:  # outputs missing from ModelStructure: assume all
        if v.causality == "output" and v.name not in deps:
            deps[v.name] = set(inputs)
    return deps


def number(name, value, what):
    """``value`` (the setting ``name`` of ``what``) as a float, or the SystemDescriptionError
    saying it is not a number."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SystemDescriptionError(what, f"{name} = {value!r} is not a number") from None
    if math.isnan(x):
        raise SystemDescriptionError(what, f"{name} = {value!r} is not a number")
    return x


def convert_value(var, value, where, md=None, name=None):
    """The value ``value`` given for ``var`` (``name``: its ``component.variable``) as the master
    sets it, or an :class:`InvalidValueError` naming the variable, the value and what would be
    valid (a number, the range of its integer type, an enumeration's items)."""
    name = name or var.name

    def refuse(problem, valid=""):
        return InvalidValueError(where, name, value, problem, valid)

    fmi3 = md is not None and fmitypes.is_fmi3(md)
    # each converter: (the value, None), or (None, what would be valid)
    if var.type in fmitypes.FLOAT_TYPES:
        x, valid = _to_float(var, value, refuse)
    elif var.type in fmitypes.RANGES:
        x, valid = _to_integer(var, value, refuse, fmi3)
    elif var.type == "Boolean":
        x, valid = _to_boolean(value)
    elif var.type == "String":
        return str(value)
    else:
        x, valid = None, ""
    if valid is None:
        return x
    raise refuse(f"value {value!r} does not fit the {var.type} variable {var.name}", valid)


def _to_float(var, value, refuse):
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        return None, "a number"
    if math.isnan(x):
        raise refuse(
            f"value {value!r} of the {var.type} variable {var.name} is not a number",
            "a number, or +-inf where the FMU allows it",
        )
    if var.type == "Float32" and not fmitypes.check_float32(x):
        raise refuse(
            f"value {value!r} of the Float32 variable {var.name} does not fit 32 bits",
            f"|value| <= {fmitypes.FLOAT32_MAX!r}, or +-inf",
        )
    return x, None


def _to_integer(var, value, refuse, fmi3):
    """An integer or enumeration value (an enumeration also by item name), in its type's range."""
    items = _enum_items(var)
    lo, hi = fmitypes.RANGES["Int64" if fmi3 and var.type == "Enumeration" else var.type]
    if isinstance(value, str) and var.type == "Enumeration" and value in items:
        return items[value], None
    v = _whole_number(value)
    if v is not None:
        if not lo <= v <= hi:
            bits = "32 bits" if not fmi3 else ("Int64" if var.type == "Enumeration" else var.type)
            raise refuse(f"value {value!r} of the {var.type} variable {var.name} does not fit {bits}", f"{lo} .. {hi}")
        if var.type == "Enumeration" and items and v not in items.values():
            raise refuse(
                f"value {value!r} is no item of the enumeration {var.name}",
                ", ".join(f"{k} = {x}" for k, x in items.items()),
            )
        return v, None
    return None, (
        ", ".join(f"{k} = {x}" for k, x in items.items())
        if var.type == "Enumeration" and items
        else f"an integer {lo} .. {hi}"
    )


def _whole_number(value):
    """``value`` as an int when it is a whole number (not a bool), else None."""
    try:
        if isinstance(value, int) and not isinstance(value, bool):
            return value  # exact, also beyond 2**53 (Int64, UInt64)
        if isinstance(value, str) and value.strip().lstrip("+-").isdigit():
            return int(value)
        if not isinstance(value, bool) and float(value) == int(float(value)):
            return int(float(value))
    except (TypeError, ValueError, OverflowError):
        pass
    return None


def _to_boolean(value):
    if isinstance(value, bool) or value in (0, 1):
        return bool(value), None
    if isinstance(value, str) and value.lower() in ("true", "false", "0", "1"):
        return value.lower() in ("true", "1"), None
    return None, "True or False"


def check(
    system: System,
    *,
    parameters: abc.Mapping[str, Any] | None = None,
    start_time: float | None = None,
    stop_time: float | None = None,
    step_size: float | None = None,
    record: abc.Iterable[str] = (),
    need_step: bool = True,
) -> "ResolvedSystem":
    """Resolve and validate a system; raises :class:`SystemDescriptionError` (naming the
    system description file too, when the system was read from one). See :func:`_check`."""
    try:
        return _check(
            system,
            parameters=parameters,
            start_time=start_time,
            stop_time=stop_time,
            step_size=step_size,
            record=record,
            need_step=need_step,
        )
    except SystemDescriptionError as exc:
        source = getattr(system, "source", None)
        if source is None or str(exc).startswith(Path(source).name + ":"):
            raise
        raise SystemDescriptionError(f"{Path(source).name}: {exc.element}", str(exc)[len(exc.element) + 2 :]) from None


def _check(system, *, parameters=None, start_time=None, stop_time=None, step_size=None, record=(), need_step=True):
    """Resolve and validate a system; raises :class:`SystemDescriptionError`.

    Parameters
    ----------
    system : System
    parameters : dict, optional
        ``{"component.variable": value}`` overriding the system's parameter values.
    start_time, stop_time, step_size : float, optional
        Override the system's default experiment.
    record : sequence of str
        Extra ``"component.variable"`` names to record.

    The stages, in order: the system itself, the experiment, the components (their FMUs and
    connectors), parameter values, connections (with their transforms), recorded variables.
    """
    _check_shape(system)
    single = system.single  # a single FMU (cosim.single_fmu): its own defaults
    t0, t1 = _experiment_times(system, single, start_time, stop_time)
    h = _experiment_step(system, single, step_size, need_step, t0, t1)
    notes = list(system.warnings or [])
    comps = _resolve_components(system, notes)
    resolver = _Resolver(system, comps)
    _assign_parameters(system, parameters, resolver, notes)
    connections, transforms = _resolve_connections(system, resolver)
    extra = _recorded(record, single, connections, resolver)
    return ResolvedSystem(
        comps, connections, extra, t0, t1, h, transforms, notes, tolerance=system.tolerance, single=single is not None
    )


def _check_shape(system):
    """Refuse what is not a System, a system without components, and a single FMU
    (System.single) that has more than one component or any connection."""
    if not isinstance(system, System):
        raise SystemDescriptionError("system", f"{type(system).__name__} is not a cosim.System")
    if not system.components:
        raise SystemDescriptionError(
            f"system {system.name!r}",
            "has no components"
            + (
                ": cosim.simulate runs it as the values of its connectors (cosim.no_fmu), there are no FMUs to check"
                if system.system_connectors is not None
                else ""
            ),
        )
    if system.single is not None and (len(system.components) != 1 or system.connections):
        raise SystemDescriptionError(
            f"system {system.name!r}",
            "a single FMU (System.single) has one component and no connections",
            "System.single = None",
        )


def _experiment_times(system, single, start_time, stop_time):
    """``(t0, t1)``: the caller's start and stop time, else the system's, else (stop time of a
    single FMU) its DefaultExperiment's."""
    t0 = number("start_time", system.start_time if start_time is None else start_time, "experiment")
    t1 = system.stop_time if stop_time is None else stop_time
    if t1 is None and single is not None:
        t1 = single.stop_time(t0)
    if t1 is None:
        raise SystemDescriptionError(
            "experiment", "no stop time: give stop_time= or a DefaultExperiment stopTime in the system description"
        )
    t1 = number("stop_time", t1, "experiment")
    if not math.isfinite(t0) or not math.isfinite(t1) or not t1 > t0:
        raise SystemDescriptionError("experiment", f"stop time {t1!r} must be finite and after the start time {t0!r}")
    return t0, t1


def _experiment_step(system, single, step_size, need_step, t0, t1):
    """The step size: the caller's, else the system's, else a single FMU's; None only when
    not ``need_step``."""
    h = system.step_size if step_size is None else step_size
    if h is None and single is not None:
        h = single.step_size(t0, t1)
    if h is None and need_step:
        raise SystemDescriptionError("experiment", "no step size: give step_size=")
    if h is not None:
        h = number("step_size", h, "experiment")
        if not (math.isfinite(h) and h > 0.0):
            raise SystemDescriptionError("experiment", f"step size {h!r} must be finite and > 0")
    return h


def _resolve_components(system, notes):
    """``{name: ResolvedComponent}`` in system order; refuses FMUs used twice that can be
    instantiated only once per process."""
    comps = {}
    used = _used_connectors(system)
    for c in system.components:
        comps[c.name] = _resolve_component(system, c, comps, used, notes)
    _check_once_per_process(comps)
    return comps


def _resolve_component(system, c, comps, used, notes):
    """One component: its name, its FMU (readable, runnable) and its declared connectors."""
    where = f"component {c.name!r}"
    if not isinstance(c.name, str) or not c.name or c.name.startswith(".") or c.name.endswith(".") or ".." in c.name:
        raise SystemDescriptionError(
            where, "a component name must be a non-empty string, dots only between parts (sub.comp)"
        )
    if c.name in comps:
        raise SystemDescriptionError(where, "is defined twice")
    path = Path(c.fmu)
    if not path.is_file():
        raise SystemDescriptionError(where, f"FMU file {str(path)!r} does not exist")
    try:
        md = files.model_description(path, system.archive_limits)
    except SystemDescriptionError:
        raise
    except Exception as exc:  # fmpy raises plain exceptions for broken archives
        raise SystemDescriptionError(where, f"{str(path)!r} is not a readable FMU: {exc}") from None
    implementation = _check_interface(md, path, where, c.implementation)
    variables = {v.name: v for v in md.modelVariables}
    _check_connectors(c, path, md, variables, used, notes)
    return ResolvedComponent(
        c.name,
        path,
        md,
        variables,
        [v.name for v in md.modelVariables if v.causality == "input"],
        _dependencies(md),
        [],
        {n: fmitypes.row_type(md, v) for n, v in variables.items()},
        implementation,
        c.isolation,
    )


def _check_connectors(c, path, md, variables, used, notes):
    """A component's declared connectors: each names a variable of the FMU (else, when nothing
    connects or binds it, a warning) of the declared type."""
    for cname, decl in (c.connectors or {}).items():
        typ = decl[1]
        cwhere = f"connector {c.name}.{cname}"
        if cname not in variables:
            if (c.name, cname) in used:
                raise SystemDescriptionError(cwhere, f"{path.name} has no variable {cname!r}")
            note = f"{cwhere}: {path.name} has no variable {cname!r}; nothing connects or binds it, ignored"
            notes.append(note)
            # stacklevel 5: this, _resolve_component, _resolve_components, _check -> check, as before
            warnings.warn(note, stacklevel=5)
            continue
        if typ is not None and not fmitypes.declared_type_matches(typ, md, variables[cname]):
            fits = fmitypes.declared_types(md, variables[cname])
            raise SystemDescriptionError(
                cwhere,
                f"type mismatch: declared {typ}, the FMU's variable is {variables[cname].type}",
                f"FMI {'3.0' if fmitypes.is_fmi3(md) else '2.0'} {variables[cname].type}: ssc:" + " or ssc:".join(fits),
            )


def _check_once_per_process(comps):
    """Refuse two components of one FMU file whose FMU can be instantiated only once per process."""
    per_file = {}
    for rc in comps.values():
        per_file.setdefault(str(rc.fmu.resolve()), []).append(rc.name)
    for names in per_file.values():
        rc = comps[names[0]]
        interface = getattr(
            rc.model_description, "modelExchange" if rc.implementation == "ModelExchange" else "coSimulation"
        )
        if len(names) > 1 and interface.canBeInstantiatedOnlyOncePerProcess:
            raise SystemDescriptionError(
                f"components {', '.join(map(repr, names))}",
                f"{rc.fmu.name} can be instantiated only once per process",
                "one instance of this FMU",
            )


class _Resolver:
    """Names -> :class:`ResolvedVariable` against the resolved components, and the units of
    connectors."""

    def __init__(self, system, comps):
        self.system = system
        self.comps = comps
        self.single = system.single
        self.units = _unit_table(system, [rc.model_description for rc in comps.values()])
        self.by_name = {c.name: c for c in system.components}

    def resolve(self, path, what, arrays=False):
        comps = self.comps
        if self.single is not None:
            return self.resolve_plain(path, what, arrays)
        comp, var = split_path(path, what, comps)
        if comp not in comps:
            raise SystemDescriptionError(what, f"unknown component {comp!r}", "components: " + ", ".join(comps))
        rc = comps[comp]
        if var not in rc.variables:
            names = sorted(rc.variables)
            raise SystemDescriptionError(what, f"{comp} has no variable {var!r}", "variables: " + ", ".join(names[:40]))
        v = rc.variables[var]
        _check_usable(rc, v, what, arrays)
        return ResolvedVariable(
            comp,
            var,
            v.valueReference,
            v.type,
            v.causality,
            v.variability or "continuous",
            _array_shape(rc, v, what) if arrays and getattr(v, "dimensions", None) else (),
        )

    def resolve_plain(self, name, what, arrays=False):
        rc = self.comps[self.system.components[0].name]
        var = rc.variables.get(name) if isinstance(name, str) else None
        if var is None:
            prefix = rc.name + "."
            if isinstance(name, str) and name.startswith(prefix) and name[len(prefix) :] in rc.variables:
                raise SystemDescriptionError(
                    what, f"a single FMU's variables are named without the {prefix} prefix", repr(name[len(prefix) :])
                )
            names = sorted(rc.variables)
            raise SystemDescriptionError(
                what, f"{rc.fmu.name} has no variable {name!r}", "variables: " + ", ".join(names[:40])
            )
        _check_usable(rc, var, what, arrays)
        return ResolvedVariable(
            rc.name,
            var.name,
            var.valueReference,
            var.type,
            var.causality,
            var.variability or "continuous",
            _array_shape(rc, var, what) if arrays and getattr(var, "dimensions", None) else (),
            plain=True,
        )

    def connector_unit(self, comp, name):
        decl = (self.by_name[comp].connectors or {}).get(name)
        return decl[2] if decl is not None and len(decl) > 2 else None


def _assign_parameters(system, parameters, resolver, notes):
    """Parameter values, the system's then the caller's, appended to the components' start
    values (converted to the variable's unit and type; a later value of one variable wins)."""
    single, comps = resolver.single, resolver.comps
    values = [
        (
            k if single is not None else f"{c.name}.{k}",
            v,
            f"parameter {c.name}.{k} of component {c.name!r}",
            k in c.bound,
            c.name,
        )
        for c in system.components
        for k, v in c.parameters.items()
    ]
    for k, v in (parameters or {}).items():
        values.append((k, v, f"parameter {k!r}", False, None))
    assigned = {}
    for path, value, what, soft, owner in values:
        if soft and path[len(owner) + 1 :] not in comps[owner].variables:
            note = (
                f"{what}: {comps[owner].fmu.name} has no variable {path[len(owner) + 1 :]!r}; the SSD's "
                "binding is ignored (SSP: names that match no variable are ignored)"
            )
            notes.append(note)
            warnings.warn(note, stacklevel=3)  # this, _check -> check, as before
            continue
        rv = resolver.resolve(path, what)
        assigned[(rv.component, rv.name)] = _parameter_value(rv, value, what, owner, resolver)
    for (comp, _), (var, value) in assigned.items():
        comps[comp].start_values.append((var, value))


def _parameter_value(rv, value, what, owner, resolver):
    """``(ModelVariable, value)`` of one parameter value: the variable must be settable; a
    component's own value in a unit of its own is converted to the variable's unit."""
    comps = resolver.comps
    var = comps[rv.component].variables[rv.name]
    if var.causality == "structuralParameter":
        raise SystemDescriptionError(
            what,
            f"{rv.path} is a structural parameter, which FMI 3.0 sets in "
            "configuration mode; the master does not use configuration mode",
            "parameters, inputs, variables with initial exact or approx",
        )
    if var.causality not in SETTABLE_CAUSALITIES and var.initial not in ("exact", "approx"):
        raise SystemDescriptionError(
            what,
            f"{rv.path} (causality {var.causality}) cannot be set",
            "settable: parameters, inputs, variables with initial exact or approx",
        )
    unit = (resolver.by_name[rv.component].parameter_units or {}).get(rv.name) if owner == rv.component else None
    if unit and var.type in fmitypes.FLOAT_TYPES:
        a, b = unit_conversion(
            unit, resolver.connector_unit(rv.component, rv.name) or variable_unit(var), resolver.units, what
        )
        value = a * float(value) + b
    return var, convert_value(var, value, what, comps[rv.component].model_description, rv.path)


def _resolve_connections(system, resolver):
    """``(connections, transforms)``: each connection from an output to an input of one type,
    one source per input; the transform (units, SSP transformation) of each end that has one."""
    comps = resolver.comps
    connections = []
    transforms = {}
    sources = {}
    for conn in system.connections:
        what = f"connection {conn.start} -> {conn.end}"
        a = resolver.resolve(conn.start, what)
        b = resolver.resolve(conn.end, what)
        a_var, b_var = _check_connection_ends(a, b, what, comps)
        a_md, b_md = comps[a.component].model_description, comps[b.component].model_description
        op = resolve_transform(
            conn,
            a_var,
            b_var,
            conn.start_unit or resolver.connector_unit(a.component, a.name) or variable_unit(a_var),
            resolver.connector_unit(b.component, b.name) or variable_unit(b_var),
            resolver.units,
            what,
            a_md,
            b_md,
        )
        if op is not None:
            transforms[(b.component, b.name)] = op
        if b.path in sources:
            raise SystemDescriptionError(
                what, f"input {b.path} already has a source, {sources[b.path]}", "one source per input"
            )
        sources[b.path] = a.path
        connections.append((a, b))
    return connections, transforms


def _check_connection_ends(a, b, what, comps):
    """``(start ModelVariable, end ModelVariable)`` of a connection from the output ``a`` to the
    input ``b`` of one type (across FMI 2.0 and 3.0: the types that correspond)."""
    if a.causality != "output":
        raise SystemDescriptionError(
            what, f"start {a.path} is an {a.causality}, not an output", "a connection goes from an output to an input"
        )
    if b.causality != "input":
        raise SystemDescriptionError(
            what, f"end {b.path} is an {b.causality}, not an input", "a connection goes from an output to an input"
        )
    a_var = comps[a.component].variables[a.name]
    b_var = comps[b.component].variables[b.name]
    a_md, b_md = comps[a.component].model_description, comps[b.component].model_description
    if fmitypes.connect_key(a_md, a_var) != fmitypes.connect_key(b_md, b_var):
        same = fmitypes.is_fmi3(a_md) == fmitypes.is_fmi3(b_md)
        raise SystemDescriptionError(
            what,
            f"type mismatch: {a.path} is {a.type if same else fmitypes.type_label(a_md, a_var)}, "
            f"{b.path} is {b.type if same else fmitypes.type_label(b_md, b_var)}",
            "connect variables of one type"
            if same
            else "connect variables of one type; across FMI 2.0 and 3.0: Real <-> Float64, "
            "Integer <-> Int32, Boolean <-> Boolean, String <-> String",
        )
    return a_var, b_var


def _recorded(record, single, connections, resolver):
    """The recorded variables beside the connected outputs: a single FMU's default outputs
    (fmpy's), then the caller's, each once."""
    extra = []
    connected = {a.path for a, _ in connections}
    if single is not None:  # fmpy's default outputs, then the caller's
        record = list(single.outputs) + list(record or ())
    for path in record or ():
        rv = resolver.resolve(path, f"recorded variable {path!r}", arrays=True)
        if rv.path not in connected and rv.path not in {e.path for e in extra}:
            extra.append(rv)
    return extra


IMPLEMENTATIONS = ("CoSimulation", "ModelExchange", "any")  # SSP's ssd:Component implementation


def _check_interface(md, path, where, implementation=None):
    """Refuse what the master cannot run: anything but an FMI 2.0 or 3.0 FMU with the interface
    asked for (``implementation``: "CoSimulation", "ModelExchange", "any" or None - co-simulation
    when the FMU has it, else Model Exchange), and FMI 3.0 FMUs that need clocks (event mode,
    scheduled execution). Returns the interface it runs with."""
    version = str(md.fmiVersion)
    if version not in ("2.0",) and not version.startswith("3."):
        raise SystemDescriptionError(where, f"{path.name} is an FMI {version} FMU", "FMI 2.0 or 3.0 FMUs")
    if implementation == "ModelExchange" and md.modelExchange is None:
        raise SystemDescriptionError(
            where, f"{path.name} has no Model Exchange interface", "implementation CoSimulation"
        )
    wants_me = implementation == "ModelExchange" or (
        implementation in (None, "any") and md.coSimulation is None and md.modelExchange is not None
    )
    if md.coSimulation is None and not wants_me:
        others = [
            k
            for k, a in (("Model Exchange", "modelExchange"), ("Scheduled Execution", "scheduledExecution"))
            if getattr(md, a, None)
        ]
        raise SystemDescriptionError(
            where,
            f"{path.name} has no co-simulation interface (FMI {version}"
            f"{', ' + ' and '.join(others) + ' only' if others else ''})",
            "FMI 2.0 or 3.0 co-simulation or Model Exchange FMUs",
        )
    if fmitypes.is_fmi3(md):
        clocked = [v.name for v in md.modelVariables if v.type == "Clock" or getattr(v, "clocks", None)]
        if clocked:
            raise SystemDescriptionError(
                where,
                f"{path.name} has clocks ({', '.join(clocked[:5])}"
                f"{' ...' if len(clocked) > 5 else ''}), which need event mode; "
                "the master does not support clocks",
                "FMI 3.0 co-simulation FMUs without clocks",
            )
    return "ModelExchange" if wants_me else "CoSimulation"


def _array_shape(rc, var, what):
    """The dimensions of an FMI 3.0 array: each Dimension's start, or the start value of the
    structural parameter it names (the master never changes structural parameters)."""
    shape = []
    for d in var.dimensions:
        size = d.start
        if size is None and d.variable is not None:
            size = d.variable.start
        try:
            n = int(str(size).strip())
        except (TypeError, ValueError):
            raise SystemDescriptionError(
                what,
                f"the size of the array {rc.name}.{var.name} is not known "
                f"(Dimension {d.valueReference!r} has no start value)",
            ) from None
        shape.append(n)
    return tuple(shape)


def _check_usable(rc, var, what, arrays=False):
    """Refuse, by name, a variable the master cannot set, exchange or record: FMI 3.0 Binary
    and Clock variables, and arrays (variables with Dimension elements) unless ``arrays``
    (recorded variables: one column per element)."""
    if var.type in fmitypes.UNSUPPORTED3:
        raise SystemDescriptionError(
            what,
            f"{rc.name}.{var.name} is a {var.type} variable: {fmitypes.UNSUPPORTED3[var.type]}",
            "Float32/64, Int8..UInt64, Boolean, String, Enumeration variables",
        )
    if getattr(var, "dimensions", None) and not arrays:
        raise SystemDescriptionError(
            what,
            f"{rc.name}.{var.name} is an array ({len(var.dimensions)} "
            "Dimension element(s)); the master connects and sets scalar "
            "variables only (arrays can be recorded)",
            "scalar variables",
        )


def _used_connectors(system):
    """``{(component, connector)}`` that a connection or a parameter value names."""
    names = {c.name for c in system.components}
    used = set()
    for conn in system.connections:
        for path in (conn.start, conn.end):
            if isinstance(path, str) and "." in path:
                used.add(split_path(path, "connection", names))
    for c in system.components:
        used.update((c.name, k) for k in c.parameters)
    return used


def check_fields(obj):
    """The field types of a new System, Component or Connection (their ``__post_init__``)."""
    kind = type(obj).__name__
    if isinstance(obj, Component):
        check_path(f"Component {obj.name!r} fmu", obj.fmu)
        if obj.implementation is not None and obj.implementation not in IMPLEMENTATIONS:
            refuse(
                f"Component {obj.name!r} implementation", obj.implementation, " or ".join(map(repr, IMPLEMENTATIONS))
            )
        if obj.isolation is not None and obj.isolation not in ISOLATIONS:
            refuse(f"Component {obj.name!r} isolation", obj.isolation, "'process' or None")
        for attr in ("parameters", "connectors", "parameter_units"):
            value = getattr(obj, attr)
            if not isinstance(value, abc.Mapping):
                refuse(
                    f"Component {obj.name!r} {attr}",
                    value,
                    "a mapping {name: value}" + (', e.g. {"k1": -2.0}' if attr == "parameters" else ""),
                )
    elif isinstance(obj, Connection):
        for attr in ("start", "end"):
            value = getattr(obj, attr)
            if not isinstance(value, str):
                refuse(f"Connection {attr}", value, 'a "component.variable" name')
    elif isinstance(obj, System):
        for attr, cls in (("components", Component), ("connections", Connection)):
            value = getattr(obj, attr)
            if not isinstance(value, (list, tuple)):
                refuse(f"{kind} {attr}", value, f"a list of cosim.{cls.__name__}")
            for item in value:
                if not isinstance(item, cls):
                    refuse(
                        f"{kind} {attr}",
                        item,
                        f"a list of cosim.{cls.__name__}",
                        f"the entry {show(item)} is not a cosim.{cls.__name__}",
                    )
        if obj.archive_limits is not None and not isinstance(obj.archive_limits, files.ArchiveLimits):
            refuse(f"{kind} archive_limits", obj.archive_limits, "None or a cosim.files.ArchiveLimits")
