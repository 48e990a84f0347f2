"""The FMI 3.0 base of a slave class (pythonfmu3 0.3.4):
``class Reactor(ReactorModel, Fmi3Model, Fmi3Slave)`` - pythonfmu3's builder and binary find
the slave class with a regular expression that needs ``Fmi3Slave`` written in its class line.

It maps the declarations of :class:`fmi_support.FmiModel` onto pythonfmu3's variable classes
(Real -> Float64, Integer -> Int32), adds the independent variable ``time`` FMI 3.0 asks for,
names FMI 3.0's entry points, takes the experiment the guard hands over (pythonfmu3 drops the
start time and tolerance of fmi3EnterInitializationMode) and completes what pythonfmu3 leaves
out of modelDescription.xml (units, min/max, exact start values, output dependencies, initial
unknowns' dependencies, the instantiation-token placeholder the build replaces by a
content-derived one, no build date).
"""

import math
from xml.etree.ElementTree import Element, SubElement

from pythonfmu3 import Fmi3Slave
from pythonfmu3.default_experiment import DefaultExperiment
from pythonfmu3.enums import Fmi3Causality, Fmi3Initial, Fmi3Status, Fmi3Variability
from pythonfmu3.variables import Boolean, Float64, Int32, Int64, String, UInt64

from .fmi_support import FmiModel, fmi_safe
from .fmi_unguarded import STEP, Refused, entry_points

# The guard (guard/fmi3_guard.c) sets (start time, stop time or NaN, tolerance or NaN, 1 for a
# Model Exchange instance else 0) through fmi3SetFloat64 on this value reference before
# fmi3EnterInitializationMode: no variable has it
# and the guard refuses it from a host (pythonfmu3 hands value references to Python as C ints).
EXPERIMENT_VR = 2147483647
_TYPES = {"float64": Float64, "int32": Int32, "int64": Int64, "uint64": UInt64, "boolean": Boolean, "string": String}


class _NoDiscreteStates:
    """What update_discrete_states answers (read by attribute name by pythonfmu3's binary): these
    models have no discrete states, no events and never end the simulation themselves."""

    discreteStatesNeedUpdate = terminateSimulation = False
    nominalContinuousStatesChanged = valuesOfContinuousStatesChanged = nextEventTimeDefined = False
    nextEventTime = 0.0


# the attributes of <ModelExchange> beside those it shares with <CoSimulation> (modelIdentifier,
# needsExecutionTool, the FMU-state abilities ...), for a model with continuous states and none
# of the optional features (pythonfmu3 0.3.4 writes needsCompletedIntegratorStep from a stale
# loop variable, so the element is written here)
ME_ATTRIBUTES = dict(needsCompletedIntegratorStep="false", providesEvaluateDiscreteStates="false")
SHARED_ATTRIBUTES = (
    "modelIdentifier",
    "needsExecutionTool",
    "canBeInstantiatedOnlyOncePerProcess",
    "canGetAndSetFMUState",
    "canSerializeFMUState",
)


class Fmi3Model(FmiModel, Fmi3Slave):
    """FmiModel on pythonfmu3 0.3.4: FMI 3.0 co-simulation (no event mode) and, for a model
    with continuous states (:meth:`FmiModel.derivative`), Model Exchange (no event indicators,
    no discrete states), whose state machine is the guard's (guard/fmi3_guard.c)."""

    REAL, INTEGER = Float64, Int32
    CAUSALITY, VARIABILITY, INITIAL, ERROR = Fmi3Causality, Fmi3Variability, Fmi3Initial, Fmi3Status.error
    GETS = {
        "get_float64": math.nan,
        "get_int32": 0,
        "get_int64": 0,
        "get_uint64": 0,
        "get_boolean": False,
        "get_string": "",
    }
    KINDS = {
        "Float64": "Real",
        "Int32": "Integer",
        "Int64": "Integer",
        "UInt64": "Integer",
        "Boolean": "Boolean",
        "String": "String",
    }
    TYPES = _TYPES
    DISCARDED = STEP  # the state after a discarded step (fmi_unguarded.Rules)
    REAL_GET = "get_float64"
    CALLS = entry_points("fmi3", {t: cls.__name__ for t, cls in _TYPES.items()}, "FMUState")
    BINARIES = "x86_64-linux"
    DEFAULT_EXPERIMENT = DefaultExperiment
    DESERIALIZE = "fmi3DeserializeFMUState"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self._add(
            Float64(
                "time",
                causality=Fmi3Causality.independent,
                variability=Fmi3Variability.continuous,
                description="simulation time",
            )
        )

    def declare_derivative(self, state, index, description):
        self._add(
            Float64(
                f"der({state})",
                causality=Fmi3Causality.local,
                variability=Fmi3Variability.continuous,
                initial=Fmi3Initial.calculated,
                derivative=self.vr(state),
                description=description,
                getter=lambda: self._derivative(index),
            )
        )

    def _derivative(self, index):
        return self.derivatives()[index]

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        if self._states:
            cs = root.find("CoSimulation")
            me = Element("ModelExchange", {k: cs.get(k) for k in SHARED_ATTRIBUTES if k in cs.attrib})
            me.attrib.update(ME_ATTRIBUTES)
            root.insert(list(root).index(cs), me)
        nodes, structure = self.complete_xml(root, "instantiationToken", "Float64", lambda node: node)
        vrs = {node.get("name"): int(node.get("valueReference")) for node in nodes}
        # an output's dependencies: its inputs only, as in the FMI 2.0 set - FMI 3.0 counts the
        # continuous states among the knowns too, but OMSimulator 3 reads FMI 3.0 dependencies as
        # FMI 2.0 indices, and the states listed (w1 of w1, z of u) made a false feedthrough from
        # u there (its co-simulation trace moved by 6e-5); the derivatives list their states
        outputs = [v.name for v in self.vars.values() if v.causality == Fmi3Causality.output]
        derivatives = [f"der({name})" for name in self._states]
        for name in outputs:
            SubElement(
                structure,
                "Output",
                valueReference=str(vrs[name]),
                dependencies=self.dependency_list(self.output_dependencies, name, vrs),
            )
        for name in derivatives:
            SubElement(
                structure,
                "ContinuousStateDerivative",
                valueReference=str(vrs[name]),
                dependencies=self.dependency_list(self.output_dependencies, name, vrs),
            )
        for name in outputs + derivatives:
            SubElement(
                structure,
                "InitialUnknown",
                valueReference=str(vrs[name]),
                dependencies=self.dependency_list(self.initial_dependencies, name, vrs),
            )
        return root

    # -- fast scalar access (no per-call type checks) ------------------------------------
    get_float64 = FmiModel.real_getters

    @fmi_safe
    def set_float64(self, vrs, values):
        if vrs and vrs[0] == EXPERIMENT_VR:
            start, stop, tolerance = (None if v != v else v for v in values[:3])
            self.model_exchange = values[3:] == [1.0]  # the instance's interface
            self.setup_experiment(start, stop, tolerance)
            return
        self.real_setters(vrs, values)

    def setup_experiment(self, start_time, stop_time, tolerance):
        super().setup_experiment(start_time, stop_time, tolerance)
        self.time = start_time

    @fmi_safe
    def do_step(self, current_time, step_size):
        """fmi3DoStep: :meth:`FmiModel.checked_step`, then the independent variable ``time``."""
        ok = self.checked_step(self._step, current_time, step_size)
        if ok:
            self.time = current_time + step_size
        return ok

    # -- Model Exchange (the guard checks the state machine, the counts and the values) --------
    # pythonfmu3's binary reads as many list items as it was asked for without checking: every
    # entry point returns a list of the right length, NaN where it failed (logged: an error)
    def _me_values(self, fn, compute):
        n = len(self._states)
        try:
            if not self._guarded:
                self.error(f"{fn}: Model Exchange needs the guard in front (binaries/x86_64-linux)")
            return [float(x) for x in compute()]
        except Refused:
            raise
        except Exception as exc:
            self.error(f"{fn}: {exc}")
            return [math.nan] * n

    @fmi_safe
    def get_continuous_state_derivatives(self):
        return self._me_values("fmi3GetContinuousStateDerivatives", self.derivatives)

    @fmi_safe
    def get_continuous_states(self):
        return self._me_values("fmi3GetContinuousStates", lambda: [getattr(self, n) for n in self._states])

    @fmi_safe
    def get_nominals_of_continuous_states(self, size):
        return self._me_values("fmi3GetNominalsOfContinuousStates", lambda: [1.0] * len(self._states))

    @fmi_safe
    def set_continuous_states(self, values):
        def put():
            for name, value in zip(self._states, values, strict=True):
                setattr(self, name, float(value))
            return ()

        self._me_values("fmi3SetContinuousStates", put)

    @fmi_safe
    def set_time(self, time):
        self._me_values("fmi3SetTime", lambda: setattr(self, "time", float(time)) or ())

    @fmi_safe
    def get_number_of_continuous_states(self):
        return len(self._states)

    @fmi_safe
    def get_number_of_event_indicators(self):
        return 0

    @fmi_safe
    def get_event_indicators(self):
        return []

    @fmi_safe
    def update_discrete_states(self):
        self._me_values("fmi3UpdateDiscreteStates", lambda: ())
        return _NoDiscreteStates()
