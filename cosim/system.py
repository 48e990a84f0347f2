"""The system description: components (FMUs), connections and parameter values, as data.

Names follow python-control's style: a variable of a component is ``"component.variable"``.
:func:`check` resolves a :class:`System` against the FMUs' model descriptions and reports
every problem as a :class:`SystemDescriptionError` naming the element, before any FMU is
instantiated.
"""
import math
from dataclasses import dataclass, field
from pathlib import Path

from fmpy import read_model_description

from .errors import SystemDescriptionError

SETTABLE_CAUSALITIES = ("parameter", "input")


@dataclass
class Component:
    """One FMU instance: its name, its ``.fmu`` file and its parameter values."""

    name: str
    fmu: Path
    parameters: dict = field(default_factory=dict)
    connectors: dict = field(default_factory=dict)   # declared in an SSD: name -> (kind, type)


@dataclass
class Connection:
    """``start`` (an output, ``"component.variable"``) feeds ``end`` (an input)."""

    start: str
    end: str


@dataclass
class System:
    """A co-simulation system: components, connections and a default experiment."""

    components: list
    connections: list = field(default_factory=list)
    name: str = "System"
    start_time: float = 0.0
    stop_time: float = None
    step_size: float = None
    source: Path = None
    _cleanup: object = field(default=None, repr=False, compare=False)

    def component(self, name):
        for c in self.components:
            if c.name == name:
                return c
        raise SystemDescriptionError(f"component {name!r}", "is not in the system",
                                     "components: " + ", ".join(c.name for c in self.components))

    def close(self):
        """Remove the temporary folder an ``.ssp`` archive was extracted into, if any."""
        if self._cleanup is not None:
            self._cleanup()
            self._cleanup = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class ResolvedVariable:
    component: str
    name: str
    value_reference: int
    type: str
    causality: str
    variability: str

    @property
    def path(self):
        return f"{self.component}.{self.name}"


@dataclass
class ResolvedComponent:
    name: str
    fmu: Path
    model_description: object
    variables: dict                       # name -> fmpy ModelVariable
    inputs: list                          # names of inputs
    outputs: dict                         # output name -> set of input names it depends on
    start_values: list                    # [(ModelVariable, value)] in order of application


@dataclass
class ResolvedSystem:
    components: dict                      # name -> ResolvedComponent (system order)
    connections: list                     # [(start ResolvedVariable, end ResolvedVariable)]
    record: list                          # [ResolvedVariable] recorded beside connected outputs
    start_time: float
    stop_time: float
    step_size: float


def split_path(path, what):
    if not isinstance(path, str) or "." not in path or path.startswith(".") or path.endswith("."):
        raise SystemDescriptionError(what, f"{path!r} is not a 'component.variable' name")
    comp, var = path.split(".", 1)
    return comp, var


def _dependencies(md):
    """Output name -> set of input names, from ModelStructure (all inputs when not given)."""
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    deps = {}
    for unknown in md.outputs:
        d = unknown.dependencies            # None: attribute absent, depends on all inputs
        deps[unknown.variable.name] = inputs if d is None else \
            {v.name for v in d if v.causality == "input"}
    for v in md.modelVariables:           # outputs missing from ModelStructure: assume all
        if v.causality == "output" and v.name not in deps:
            deps[v.name] = set(inputs)
    return deps


def _number(name, value, what):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SystemDescriptionError(what, f"{name} = {value!r} is not a number") from None
    if math.isnan(x):
        raise SystemDescriptionError(what, f"{name} = {value!r} is not a number")
    return x


def _convert(var, value, where):
    if var.type == "Real":
        try:
            return float(value)
        except (TypeError, ValueError):
            pass
    elif var.type in ("Integer", "Enumeration"):
        try:
            if float(value) == int(float(value)):
                return int(float(value))
        except (TypeError, ValueError, OverflowError):
            pass
    elif var.type == "Boolean":
        if isinstance(value, bool) or value in (0, 1):
            return bool(value)
        if isinstance(value, str) and value.lower() in ("true", "false", "0", "1"):
            return value.lower() in ("true", "1")
    elif var.type == "String":
        return str(value)
    raise SystemDescriptionError(where, f"value {value!r} does not fit the {var.type} variable "
                                 f"{var.name}")


def check(system, *, parameters=None, start_time=None, stop_time=None, step_size=None,
          record=(), need_step=True):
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
    """
    if not isinstance(system, System):
        raise SystemDescriptionError("system", f"{type(system).__name__} is not a cosim.System")
    if not system.components:
        raise SystemDescriptionError(f"system {system.name!r}", "has no components")
    t0 = _number("start_time", system.start_time if start_time is None else start_time, "experiment")
    t1 = system.stop_time if stop_time is None else stop_time
    if t1 is None:
        raise SystemDescriptionError("experiment", "no stop time: give stop_time= or a "
                                     "DefaultExperiment stopTime in the system description")
    t1 = _number("stop_time", t1, "experiment")
    if not math.isfinite(t0) or not math.isfinite(t1) or not t1 > t0:
        raise SystemDescriptionError("experiment", f"stop time {t1!r} must be finite and after "
                                     f"the start time {t0!r}")
    h = system.step_size if step_size is None else step_size
    if h is None and need_step:
        raise SystemDescriptionError("experiment", "no step size: give step_size=")
    if h is not None:
        h = _number("step_size", h, "experiment")
        if not (math.isfinite(h) and h > 0.0):
            raise SystemDescriptionError("experiment", f"step size {h!r} must be finite and > 0")

    comps = {}
    for c in system.components:
        where = f"component {c.name!r}"
        if not isinstance(c.name, str) or not c.name or "." in c.name:
            raise SystemDescriptionError(where, "a component name must be a non-empty string "
                                         "without '.'")
        if c.name in comps:
            raise SystemDescriptionError(where, "is defined twice")
        path = Path(c.fmu)
        if not path.is_file():
            raise SystemDescriptionError(where, f"FMU file {str(path)!r} does not exist")
        try:
            md = read_model_description(str(path))
        except Exception as exc:  # fmpy raises plain exceptions for broken archives
            raise SystemDescriptionError(where, f"{str(path)!r} is not a readable FMU: {exc}") from None
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise SystemDescriptionError(where, f"{path.name} is not an FMI 2.0 co-simulation FMU")
        variables = {v.name: v for v in md.modelVariables}
        for cname, (kind, typ) in (c.connectors or {}).items():
            cwhere = f"connector {c.name}.{cname}"
            if cname not in variables:
                raise SystemDescriptionError(cwhere, f"{path.name} has no variable {cname!r}")
            if typ is not None and typ != variables[cname].type:
                raise SystemDescriptionError(cwhere, f"type mismatch: declared {typ}, the FMU's "
                                             f"variable is {variables[cname].type}")
        comps[c.name] = ResolvedComponent(
            c.name, path, md, variables,
            [v.name for v in md.modelVariables if v.causality == "input"],
            _dependencies(md), [])

    def resolve(path, what):
        comp, var = split_path(path, what)
        if comp not in comps:
            raise SystemDescriptionError(what, f"unknown component {comp!r}",
                                         "components: " + ", ".join(comps))
        rc = comps[comp]
        if var not in rc.variables:
            names = sorted(rc.variables)
            raise SystemDescriptionError(what, f"{comp} has no variable {var!r}",
                                         "variables: " + ", ".join(names[:40]))
        v = rc.variables[var]
        return ResolvedVariable(comp, var, v.valueReference, v.type, v.causality,
                                v.variability or "continuous")

    # parameter values: the system's, then the caller's
    values = [(f"{c.name}.{k}", v, f"parameter {c.name}.{k} of component {c.name!r}")
              for c in system.components for k, v in c.parameters.items()]
    for k, v in (parameters or {}).items():
        values.append((k, v, f"parameter {k!r}"))
    assigned = {}
    for path, value, what in values:
        rv = resolve(path, what)
        var = comps[rv.component].variables[rv.name]
        if var.causality not in SETTABLE_CAUSALITIES and var.initial not in ("exact", "approx"):
            raise SystemDescriptionError(what, f"{rv.path} (causality {var.causality}) cannot be set",
                                         "settable: parameters, inputs, variables with initial "
                                         "exact or approx")
        assigned[(rv.component, rv.name)] = (var, _convert(var, value, what))
    for (comp, _), (var, value) in assigned.items():
        comps[comp].start_values.append((var, value))

    connections = []
    sources = {}
    for conn in system.connections:
        what = f"connection {conn.start} -> {conn.end}"
        a = resolve(conn.start, what)
        b = resolve(conn.end, what)
        if a.causality != "output":
            raise SystemDescriptionError(what, f"start {a.path} is an {a.causality}, not an output",
                                         "a connection goes from an output to an input")
        if b.causality != "input":
            raise SystemDescriptionError(what, f"end {b.path} is an {b.causality}, not an input",
                                         "a connection goes from an output to an input")
        if a.type != b.type:
            raise SystemDescriptionError(what, f"type mismatch: {a.path} is {a.type}, "
                                         f"{b.path} is {b.type}")
        if a.type != "Real":
            raise SystemDescriptionError(what, f"{a.type} connections are not supported",
                                         "connect Real variables")
        if b.path in sources:
            raise SystemDescriptionError(what, f"input {b.path} already has a source, "
                                         f"{sources[b.path]}", "one source per input")
        sources[b.path] = a.path
        connections.append((a, b))

    extra = []
    connected = {a.path for a, _ in connections}
    for path in record or ():
        rv = resolve(path, f"recorded variable {path!r}")
        if rv.type not in ("Real", "Integer", "Boolean"):
            raise SystemDescriptionError(f"recorded variable {path!r}", f"{rv.type} cannot be recorded")
        if rv.path not in connected and rv.path not in {e.path for e in extra}:
            extra.append(rv)
    return ResolvedSystem(comps, connections, extra, t0, t1, h)
