"""Base class bundled into every FMU of this project (under an FMU-specific package name).

It completes what pythonfmu 0.7.0 leaves out of modelDescription.xml (units, initial
attributes, output dependencies, InitialUnknowns, a content-derived GUID, no build date),
declares variables with one call each, saves hidden state in FMU states, turns bad
input into a logged fmi2Discard instead of the fatal path, and gives fast scalar
accessors for get_real/set_real.
"""
import math
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Integer, Real

#: Replaced at build time by a UUID derived from the FMU's content.
GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
UNIT = "1"  # every variable of the model is normalized and dimensionless


class InputError(ValueError):
    """A bad parameter or input value; becomes a logged fmi2Discard."""


def _xml_double(x):
    if x == math.inf:
        return "INF"
    if x == -math.inf:
        return "-INF"
    return f"{x:.17g}"


class FmiModel(Fmi2Slave):
    """A model class registers its variables and does little else.

    Subclasses set ``output_dependencies`` (output name -> input names it depends on at
    communication points), ``initial_dependencies`` (output name -> names it depends on
    during initialization) and ``extra_state`` (attribute names that belong to the FMU
    state beside the registered variables).
    """

    author = "cstr-cosim"
    version = "0.1.0"
    license = "MIT"
    output_dependencies = {}
    initial_dependencies = {}
    extra_state = ()
    log_categories = {
        "logStatusWarning": "Log messages with fmi2Warning status.",
        "logStatusDiscard": "Log messages with fmi2Discard status.",
        "logStatusError": "Log messages with fmi2Error status (bad parameters, inputs, states).",
        "logStatusFatal": "Log messages with fmi2Fatal status.",
        "logAll": "Log all messages.",
    }

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.guid = GUID_PLACEHOLDER
        self._real_get = {}
        self._real_set = {}
        self._meta = {}
        self._tolerance = None

    # -- declaring variables ------------------------------------------------------------
    def _add(self, var, min_=None, max_=None):
        self.register_variable(var)
        self._meta[var.name] = (min_, max_)
        if isinstance(var, Real):
            self._real_get[var.value_reference] = var.getter
            if var.setter is not None:
                self._real_set[var.value_reference] = var.setter
        return var

    def parameter(self, name, start, description, *, integer=False, tunable=False,
                  min_=None, max_=None):
        """A parameter (causality parameter, initial exact) backed by ``self.<name>``."""
        setattr(self, name, start)

        def setter(value, _name=name):
            setattr(self, _name, value)
            self.parameters_changed(_name)

        cls = Integer if integer else Real
        return self._add(cls(name, causality=Fmi2Causality.parameter,
                             variability=Fmi2Variability.tunable if tunable else Fmi2Variability.fixed,
                             initial=Fmi2Initial.exact, description=description, setter=setter),
                         min_, max_)

    def parameters_changed(self, name):
        """Called after a parameter is set; subclasses drop cached configuration here."""

    def input(self, name, start, description):
        """A continuous Real input backed by ``self.<name>``."""
        setattr(self, name, start)
        return self._add(Real(name, causality=Fmi2Causality.input, description=description))

    def output(self, name, description, getter=None):
        """A continuous Real output, initial calculated; ``getter`` computes it when read."""
        if getter is None and not hasattr(self, name):
            setattr(self, name, 0.0)
        return self._add(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.calculated,
                              description=description, getter=getter))

    def local(self, name, start, description):
        """A local continuous Real (part of the FMU state), initial exact."""
        setattr(self, name, start)
        return self._add(Real(name, causality=Fmi2Causality.local, initial=Fmi2Initial.exact,
                              description=description))

    def vr(self, name):
        """The value reference of a variable."""
        return next(v.value_reference for v in self.vars.values() if v.name == name)

    # -- modelDescription.xml -----------------------------------------------------------
    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        root.attrib.pop("generationDateAndTime", None)
        root.set("guid", GUID_PLACEHOLDER)
        cosim = root.find("CoSimulation")
        units = Element("UnitDefinitions")
        SubElement(units, "Unit", name=UNIT)
        root.insert(list(root).index(cosim) + 1, units)

        index = {}
        for pos, node in enumerate(root.find("ModelVariables"), start=1):
            name = node.get("name")
            index[name] = pos
            typed = node[0]
            if typed.tag == "Real":
                typed.set("unit", UNIT)
                if "start" in typed.attrib:
                    typed.set("start", _xml_double(float(self._real_get[int(node.get("valueReference"))]())))
            lo, hi = self._meta.get(name, (None, None))
            if lo is not None:
                typed.set("min", _xml_double(lo) if typed.tag == "Real" else str(lo))
            if hi is not None:
                typed.set("max", _xml_double(hi) if typed.tag == "Real" else str(hi))

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [v for v in self.vars.values() if v.causality == Fmi2Causality.output]
        if outputs:
            node = SubElement(structure, "Outputs")
            for v in outputs:
                deps = " ".join(str(index[d]) for d in sorted(self.output_dependencies.get(v.name, ()),
                                                             key=index.get))
                SubElement(node, "Unknown", index=str(index[v.name]), dependencies=deps)
            node = SubElement(structure, "InitialUnknowns")
            for v in outputs:
                deps = " ".join(str(index[d]) for d in sorted(self.initial_dependencies.get(v.name, ()),
                                                             key=index.get))
                SubElement(node, "Unknown", index=str(index[v.name]), dependencies=deps)
        return root

    # -- fast scalar access (no per-call type checks) ------------------------------------
    def get_real(self, vrs):
        # the getters return floats (or ints, which the C side converts alike)
        g = self._real_get
        return [g[vr]() for vr in vrs]

    def set_real(self, vrs, values):
        s = self._real_set
        for vr, value in zip(vrs, values):
            s[vr](value)

    # -- experiment ----------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time, tolerance):
        self._tolerance = tolerance

    # -- errors --------------------------------------------------------------------------
    def error(self, message):
        """Log an error message (category logStatusError)."""
        self.log(f"{self.instance_name}: {message}", Fmi2Status.error)

    def checked_step(self, step, current_time, step_size):
        """Run ``step(t, h)``; an :class:`InputError` or arithmetic failure is logged and
        becomes fmi2Discard, the model state staying as before the call."""
        try:
            if not 0.0 < step_size < math.inf:
                raise InputError(f"communication step size = {step_size!r} must be finite and > 0")
            step(current_time, step_size)
            return True
        except (InputError, ArithmeticError, ValueError) as exc:
            self.error(f"doStep(t = {current_time!r}, h = {step_size!r}) discarded: {exc}")
            return False

    # -- FMU state -----------------------------------------------------------------------
    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        for name in self.extra_state:
            state[name] = getattr(self, name)
        return state


def require_finite(name, value):
    if not math.isfinite(value):
        raise InputError(f"{name} = {value!r} is not finite")
    return value
