"""The model base bundled into every FMU of this project (under an FMU-specific package name),
the same for FMI 2.0 and FMI 3.0: a model class (reactor_model.py, ...) derives from
:class:`FmiModel` and declares its variables with one call each; the FMU's slave class adds
the version's base (fmi2_model.Fmi2Model with pythonfmu 0.7.0, fmi3_model.Fmi3Model with
pythonfmu3 0.3.4), which maps the declarations onto that version's variable classes, completes
modelDescription.xml and names the entry points.

It saves hidden state in FMU states, turns bad input into a logged error (the guard's fmiXError)
or a logged discarded step instead of the fatal path, and gives fast scalar accessors for the
Real/Float64 variables.

Both pythonfmu 0.7.0 and pythonfmu3 0.3.4 turn every Python exception into Fatal and cannot
return Error. Where our guard library is in front of their binary (guard/fmi_guard.c and
guard/fmi3_guard.c, linux only), no entry point lets an exception escape: each is wrapped
(``COMMON_ENTRY_POINTS`` and the version's get/set ones) to log the error (category
logStatusError) and return a harmless value, and the guard turns a call during which an error
was logged into Error, and enforces the state machine, causality, variability and types. Where
no guard is in front (Windows; a host loading pythonfmu's binary itself), :meth:`FmiModel.error`
logs and then raises ``Refused`` and ``fmi_unguarded.Rules`` checks what the guard would, so the
host sees Fatal, never OK (fmi_unguarded.py). A step that fails stays Discard on both. FMU
states carry the FMU's GUID (instantiation token) and a format version; they hold the whole
state (nothing derived) and every value in them passes the checks of fmiXSet* and initialization
before anything is set.
"""

import functools
import json
import math
import os
from collections.abc import Callable
from xml.etree.ElementTree import Element, SubElement

from .fmi_unguarded import PHASE_KEY, Refused, Rules, guard_in_front, outside_range, tolerance_ok

#: Replaced at build time by a UUID derived from the FMU's content.
GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
UNIT = "1"  # every variable of the model is normalized and dimensionless


class InputError(ValueError):
    """A bad parameter or input value; becomes a logged Discard of the step (or Error)."""


def xml_double(x):
    if x == math.inf:
        return "INF"
    if x == -math.inf:
        return "-INF"
    return f"{x:.17g}"


STATE_FORMAT = 1
_SAFE_DEFAULT = {"do_step": False}


def fmi_safe(method):
    """Mark an entry point as safe as it is: :class:`FmiModel` does not wrap it in :func:`_safe`."""
    method.__fmi_safe__ = True
    return method


# the entry points both binaries call; the version's get_/set_ ones come from its base (GETS)
COMMON_ENTRY_POINTS = (
    "setup_experiment",
    "enter_initialization_mode",
    "exit_initialization_mode",
    "terminate",
    "reset",
    "do_step",
    "_get_fmu_state",
    "_set_fmu_state",
)


def _safe(name, method, fill):
    @functools.wraps(method)
    def wrapper(self, *args):
        try:
            return method(self, *args)
        except Refused:  # no guard in front: already logged, into the host
            raise
        except Exception as exc:  # log, and return a harmless value (or raise: no guard)
            self.error(f"{name}: {type(exc).__name__}: {exc}")
            if name in fill and args:
                return [fill[name]] * len(args[0])
            if name == "_get_fmu_state":
                return {"__invalid__": str(exc)}
            return _SAFE_DEFAULT.get(name)

    wrapper.__fmi_safe__ = True
    return wrapper


class FmiModel:
    """A model class registers its variables and does little else.

    The FMU's slave class is ``class X(XModel, Fmi2Model)`` or ``class X(XModel, Fmi3Model,
    Fmi3Slave)``; the version base provides ``REAL``/``INTEGER`` (its variable classes),
    ``CAUSALITY``/``VARIABILITY``/``INITIAL`` (its enums), ``ERROR`` (its error status),
    ``GETS`` (entry point name -> the value a failed get fills in), ``KINDS`` (variable class
    name -> "Real", "Integer", "Boolean", "String"), ``TYPES``, ``CALLS`` (entry point -> FMI
    function name and the states it is allowed in), ``REAL_GET`` and ``DISCARDED`` (for
    fmi_unguarded.Rules), ``BINARIES`` (its Linux binaries folder), ``DEFAULT_EXPERIMENT`` and
    ``DESERIALIZE`` (the name of its state deserialization function, for messages).

    Subclasses set ``output_dependencies`` (output name -> input names it depends on at
    communication points), ``initial_dependencies`` (output name -> names it depends on
    during initialization) and ``extra_state`` (attribute name -> the rule of its values, for
    the hidden state that belongs to the FMU state beside the registered variables:
    :func:`flag`, :func:`finite_number`, ...), and override :meth:`check_state` and
    :meth:`state_restored` when they derive data from the state.
    """

    author = "cstr-cosim"
    version = "0.2.0"
    license = "MIT"
    description: str | None = None
    experiment: dict[str, float] | None = None  # the default experiment: start_time, stop_time, ...
    output_dependencies: dict[str, tuple[str, ...]] = {}
    initial_dependencies: dict[str, tuple[str, ...]] = {}
    extra_state: dict[str, Callable[[str, object], object]] = {}
    _unguarded_guid = None  # set by an instance without the guard (see error())
    log_categories = {
        "logStatusWarning": "Log messages with Warning status.",
        "logStatusDiscard": "Log messages with Discard status.",
        "logStatusError": "Log messages with Error status (bad parameters, inputs, states).",
        "logStatusFatal": "Log messages with Fatal status.",
        "logAll": "Log all messages.",
    }

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        gets = getattr(cls, "GETS", None)
        if gets is None:  # a model class without its version base yet
            return
        for name in COMMON_ENTRY_POINTS + tuple(gets) + tuple(n.replace("get_", "set_", 1) for n in gets):
            method = getattr(cls, name, None)  # own and inherited entry points alike
            if method is not None and not getattr(method, "__fmi_safe__", False):
                setattr(cls, name, _safe(name, method, gets))

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu3's base sets these per instance (None): the model class's, on both
        for name in ("description", "author", "license", "version"):
            setattr(self, name, getattr(type(self), name))
        experiment = type(self).experiment
        self.default_experiment = self.DEFAULT_EXPERIMENT(**experiment) if experiment else None
        self.guid = GUID_PLACEHOLDER
        self._fmu_guid = _guid_of(self.resources)
        self._real_get = {}
        self._real_set = {}
        self._meta = {}
        self._tolerance = None
        self._checked = {}  # check -> (the values it was passed with, its result)
        self._last_error = ""
        self._states = []  # the continuous states, in order (derivative())
        self.model_exchange = False  # a Model Exchange instance (FMI 3.0: the guard says so)
        # pythonfmu's binary passes its logger; pythonfmu's builder (no host) passes none
        self._guarded = kwargs.get("logger") is None or guard_in_front(self.resources, self.BINARIES)
        if not self._guarded:  # the guard's rules, checked here (fmi_unguarded.py)
            type(self)._unguarded_guid = self._fmu_guid
            Rules(self).install()

    # -- declaring variables ------------------------------------------------------------
    def _add(self, var, min_=None, max_=None):
        self.register_variable(var)
        self._meta[var.name] = (min_, max_)
        if isinstance(var, self.REAL):
            self._real_get[var.value_reference] = var.getter
            if var.setter is not None:
                self._real_set[var.value_reference] = var.setter
        return var

    def parameter(self, name, start, description, *, integer=False, tunable=False, min_=None, max_=None):
        """A parameter (causality parameter, initial exact) backed by ``self.<name>``."""
        setattr(self, name, start)

        def setter(value, _name=name):
            setattr(self, _name, value)
            self.parameters_changed(_name)

        cls = self.INTEGER if integer else self.REAL
        return self._add(
            cls(
                name,
                causality=self.CAUSALITY.parameter,
                variability=self.VARIABILITY.tunable if tunable else self.VARIABILITY.fixed,
                initial=self.INITIAL.exact,
                description=description,
                setter=setter,
            ),
            min_,
            max_,
        )

    def parameters_changed(self, name):
        """Called after a parameter is set; subclasses drop cached configuration here."""

    def input(self, name, start, description):
        """A continuous Real input backed by ``self.<name>``."""
        setattr(self, name, start)
        return self._add(self.REAL(name, causality=self.CAUSALITY.input, description=description))

    def output(self, name, description, getter=None):
        """A continuous Real output, initial calculated; ``getter`` computes it when read."""
        if getter is None and not hasattr(self, name):
            setattr(self, name, 0.0)
        return self._add(
            self.REAL(
                name,
                causality=self.CAUSALITY.output,
                initial=self.INITIAL.calculated,
                description=description,
                getter=getter,
            )
        )

    def local(self, name, start, description):
        """A local continuous Real (part of the FMU state), initial exact."""
        setattr(self, name, start)
        return self._add(
            self.REAL(name, causality=self.CAUSALITY.local, initial=self.INITIAL.exact, description=description)
        )

    def derivative(self, state, description):
        """Declare the variable ``state`` a continuous state, its time derivative the item of
        :meth:`derivatives` at its place: the FMI 3.0 FMU then offers Model Exchange beside
        co-simulation, with a variable ``der(state)``; on FMI 2.0 (pythonfmu 0.7.0 is
        co-simulation only) nothing more is declared."""
        self._states.append(state)
        self.declare_derivative(state, len(self._states) - 1, description)

    def declare_derivative(self, state, index, description):
        """The version's variable for the derivative of ``state`` (none here)."""

    def derivatives(self):
        """The time derivatives of the continuous states (:meth:`derivative`), in order, from the
        current inputs, parameters and states; ValueError names what is refused."""
        raise NotImplementedError

    def vr(self, name):
        """The value reference of a variable."""
        return next(v.value_reference for v in self.vars.values() if v.name == name)

    @fmi_safe
    def real_getters(self, vrs):
        """The values of Real/Float64 variables by value reference, through their getters; safe
        inline (a try block costs nothing when nothing is raised), so not wrapped by _safe."""
        g = self._real_get
        try:
            return [g[vr]() for vr in vrs]
        except Refused:
            raise
        except Exception as exc:
            self.error(f"get: {type(exc).__name__}: {exc}")
            return [math.nan] * len(vrs)

    @fmi_safe
    def real_setters(self, vrs, values):
        s = self._real_set
        try:
            for vr, value in zip(vrs, values):
                s[vr](value)
        except Refused:
            raise
        except Exception as exc:
            self.error(f"set: {type(exc).__name__}: {exc}")

    # -- modelDescription.xml ------------------------------------------------------------
    def complete_xml(self, root, token, real_tag, typed_of):
        """What pythonfmu and pythonfmu3 both leave out of modelDescription.xml: no build date,
        the GUID placeholder (root attribute ``token``) the build replaces by a content-derived
        one, the unit, exact start values (``real_tag`` variables), the declared ranges; the
        ModelStructure emptied for the version to write. ``typed_of(node)`` is the element with
        the type's attributes. Returns the variable nodes in order and the ModelStructure."""
        root.attrib.pop("generationDateAndTime", None)
        root.set(token, GUID_PLACEHOLDER)
        units = Element("UnitDefinitions")
        SubElement(units, "Unit", name=UNIT)
        root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
        nodes = list(root.find("ModelVariables"))
        for node in nodes:
            typed = typed_of(node)
            real = typed.tag == real_tag
            if real:
                typed.set("unit", UNIT)
                if "start" in typed.attrib:
                    typed.set("start", xml_double(float(self._real_get[int(node.get("valueReference"))]())))
            for key, bound in zip(("min", "max"), self._meta.get(node.get("name"), (None, None))):
                if bound is not None:
                    typed.set(key, xml_double(bound) if real else str(bound))
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        return nodes, structure

    def dependency_list(self, table, name, index):
        """The value references or indices (``index[name]``) of what ``name`` depends on in
        ``table`` (output_dependencies or initial_dependencies), space-separated, in order."""
        return " ".join(str(index[d]) for d in sorted(table.get(name, ()), key=index.get))

    # -- experiment ----------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time, tolerance):
        self._tolerance = tolerance

    # -- errors --------------------------------------------------------------------------
    def error(self, message):
        """Refuse: log the message (category logStatusError), which the guard turns into
        Error; where no guard is in front, then raise :class:`Refused` (Fatal)."""
        self.log_error(message)
        if not self._guarded:
            raise Refused(f"{self.instance_name}: {message}")

    def log_error(self, message):
        """Log an error message (category logStatusError) and go on (a discarded step)."""
        self._last_error = message
        self.log(f"{self.instance_name}: {message}", self.ERROR)

    @fmi_safe
    def do_step(self, current_time, step_size):
        """fmiXDoStep: the subclass's ``_step(t, h)`` through :meth:`checked_step` (safe as it
        is, so not wrapped again: the per-step path has one Python frame less)."""
        return self.checked_step(self._step, current_time, step_size)

    def checked_step(self, step, current_time, step_size):
        """Run ``step(t, h)``; an :class:`InputError` or arithmetic failure is logged and
        becomes Discard, the model state staying as before the call."""
        try:
            if not 0.0 < step_size < math.inf:
                raise InputError(f"communication step size = {step_size!r} must be finite and > 0")
            step(current_time, step_size)
            return True
        except Refused:
            raise
        except Exception as exc:  # InputError, arithmetic, anything: a logged discard
            self.log_error(f"doStep(t = {current_time!r}, h = {step_size!r}) discarded: {exc}")
            return False

    # -- FMU state -----------------------------------------------------------------------
    # A state holds every value the next step depends on and nothing derived: the variables
    # that hold a value (computed outputs are computed again), the hidden state named in
    # ``extra_state``, the GUID and the format. Whatever a model derives from them (its
    # integrator's setup, a validated configuration, a noise generator) it derives again in
    # :meth:`state_restored`, so a state restores the whole instance, into any instance of the
    # FMU in any state (after initialization or right after instantiation alike).
    def _get_fmu_state(self):
        state = {v.name: v.getter() for v in self.vars.values() if v.setter is not None}
        for name in self.extra_state:
            state[name] = getattr(self, name)
        state["__guid__"] = self._fmu_guid
        state["__format__"] = STATE_FORMAT
        return state

    def _set_fmu_state(self, state):
        """Restore a state only when it is complete, of this FMU and every value in it passes
        the checks the same value meets on every other path (:meth:`check_state`); otherwise
        log why and change nothing."""
        problem = self._state_problem(state)
        values = {} if problem else self._state_values(state)
        derived = None
        if not problem:
            try:
                derived = self.check_state(StateView(self, values))
            except ValueError as exc:
                problem = str(exc)
        if problem:
            self.error(f"setFMUstate refused: {problem}; the instance is unchanged")
            return
        for name, value in values.items():
            setattr(self, name, value)
        self.state_restored(derived)

    def _state_values(self, state):
        """The state's values by attribute name, Reals as floats (the meta keys left out)."""
        reals = {v.name for v in self.vars.values() if isinstance(v, self.REAL)}
        return {k: (float(v) if k in reals else v) for k, v in state.items() if k not in ("__guid__", "__format__")}

    def check_state(self, view):
        """Raise ValueError naming the first value of a state (``view``: the instance as it
        would be with the state's values) that is refused; subclasses add their
        initialization checks for a state of an initialized instance and return what they
        derive from it (handed to :meth:`state_restored`). Here: every variable within its
        declared range (as fmiXSet*), and what only the model computes (outputs and locals
        that hold a value, the time) finite, as a step leaves them."""
        for v in self.vars.values():
            if v.setter is None:
                continue
            problem = outside_range(v.name, getattr(view, v.name), self._meta.get(v.name, (None, None)))
            if problem:
                raise InputError(problem)
            if v.causality.name in ("output", "local", "independent") and isinstance(v, self.REAL):
                require_finite(v.name, getattr(view, v.name))

    def state_restored(self, derived):
        """Called after a state is set, with what :meth:`check_state` derived from it."""

    def checked(self, p, check, names):
        """``check(p)`` (``p``: the instance or a state's view), whose result depends only on
        the attributes ``names``; the last result kept while they stay the same, bit for bit,
        so that a master restoring states again and again (a rollback per step) is not
        slowed by the same checks. Only a check that passed is kept."""
        key = tuple(repr(getattr(p, n)) for n in names)
        memo = self._checked.get(check)
        if memo is not None and memo[0] == key:
            return memo[1]
        out = check(p)
        self._checked[check] = (key, out)
        return out

    def _state_problem(self, state):
        """The structure of a state: "" or why it is none of this FMU's (GUID, format, names,
        the types of the values)."""
        if not isinstance(state, dict):
            return f"a {type(state).__name__}, not an FMU state"
        if "__invalid__" in state:
            return f"unreadable ({state['__invalid__']})"
        if type(state.get("__guid__")) is not str or state.get("__guid__") != self._fmu_guid:
            return f"it belongs to the FMU with GUID {state.get('__guid__')!r}, this is {self._fmu_guid!r}"
        if type(state.get("__format__")) is not int or state.get("__format__") != STATE_FORMAT:
            return f"format {state.get('__format__')!r}, expected {STATE_FORMAT}"
        want = self._get_fmu_state_names()
        have = set(state) - {"__guid__", "__format__"}
        if have != want:
            missing, extra = sorted(want - have), sorted(have - want)
            return f"names missing {missing} or unexpected {extra}"
        kinds = {v.name: self.KINDS[type(v).__name__] for v in self.vars.values()}
        for name, value in state.items():
            if name in ("__guid__", "__format__"):
                continue
            kind = kinds.get(name)
            if kind is None:  # hidden state: its model's rule
                try:
                    self.extra_state[name](name, value)
                except ValueError as exc:
                    return str(exc)
                continue
            if not _IS_KIND[kind](value):
                expected = {"Real": "finite-size number", "Integer": "int", "Boolean": "bool", "String": "str"}[kind]
                return f"{name} = {value!r} is a {type(value).__name__}, expected a {expected}"
        return ""

    def _get_fmu_state_names(self):
        return {v.name for v in self.vars.values() if v.setter is not None} | set(self.extra_state)

    @classmethod
    def _fmu_state_from_bytes(cls, state):
        try:
            out = json.loads(state.decode("utf-8"))
            problem = "" if isinstance(out, dict) else "not a JSON object"
        except Exception as exc:  # bytes the guard let through but that are no state
            out, problem = None, f"{type(exc).__name__}: {exc}"
        guid = cls._unguarded_guid
        if guid is not None:  # no guard checked the bytes: refuse them here
            if not problem and (out.get("__guid__") != guid or PHASE_KEY not in out):
                problem = f"a state of the FMU with GUID {out.get('__guid__')!r}, this is {guid!r}"
            if problem:
                raise Refused(f"{cls.DESERIALIZE}: the bytes are not a state of this FMU ({problem})")
        return {"__invalid__": problem} if problem else out


def _guid_of(resources):
    """The FMU's GUID, from the guard's rules file in the resources folder ("" if absent)."""
    try:
        with open(os.path.join(resources or "", "fmi_guard.txt")) as f:
            for line in f:
                if line.startswith("guid "):
                    return line.split(None, 1)[1].strip()
    except OSError:
        pass
    return ""


def _is_real(x):
    """A number a Real/Float64 can hold: int or float, no bool, not too large for a float."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        float(x)
    except OverflowError:
        return False
    return True


_IS_KIND = {
    "Real": _is_real,
    "Integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
    "Boolean": lambda x: isinstance(x, bool),
    "String": lambda x: isinstance(x, str),
}


class StateView:
    """An instance as it would be with a state's values: an attribute is the state's value
    where the state has one, else the instance's. The checks of initialization read a view
    as they read the instance, so a state is checked by the same code before it is set."""

    def __init__(self, model, values):
        object.__setattr__(self, "_model", model)
        object.__setattr__(self, "_values", values)

    def __getattr__(self, name):
        values = object.__getattribute__(self, "_values")
        if name in values:
            return values[name]
        return getattr(object.__getattribute__(self, "_model"), name)

    def __setattr__(self, name, value):
        raise AttributeError(f"a state view is read-only ({name})")


# -- the rules of hidden state values (a model's ``extra_state``: name -> one of these) ------
def flag(name, value):
    if not isinstance(value, bool):
        raise InputError(f"{name} = {value!r} must be true or false")


def finite_number(name, value):
    if not _is_real(value):
        raise InputError(f"{name} = {value!r} must be a finite number")
    require_finite(name, value)


def nonnegative_number(name, value):
    finite_number(name, value)
    if not value >= 0:
        raise InputError(f"{name} = {value!r} must be a finite number >= 0")


def tolerance(name, value):
    if not tolerance_ok(value):
        raise InputError(
            f"{name} = {value!r} must be undefined (null) or a number in (0, 1), as the experiment's tolerance"
        )


def require_finite(name, value):
    if not math.isfinite(value):
        raise InputError(f"{name} = {value!r} is not finite")
    return value
