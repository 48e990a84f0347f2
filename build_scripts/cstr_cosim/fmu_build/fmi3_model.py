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
from xml.etree.ElementTree import SubElement

from pythonfmu3 import Fmi3Slave
from pythonfmu3.default_experiment import DefaultExperiment
from pythonfmu3.enums import Fmi3Causality, Fmi3Initial, Fmi3Status, Fmi3Variability
from pythonfmu3.variables import Boolean, Float64, Int32, Int64, String, UInt64

from .fmi_support import FmiModel, fmi_safe
from .fmi_unguarded import STEP, entry_points

# The guard (guard/fmi3_guard.c) sets (start time, stop time or NaN, tolerance or NaN) through
# fmi3SetFloat64 on this value reference before fmi3EnterInitializationMode: no variable has it
# and the guard refuses it from a host (pythonfmu3 hands value references to Python as C ints).
EXPERIMENT_VR = 2147483647
_TYPES = {"float64": Float64, "int32": Int32, "int64": Int64, "uint64": UInt64, "boolean": Boolean, "string": String}


class Fmi3Model(FmiModel, Fmi3Slave):
    """FmiModel on pythonfmu3 0.3.4 (FMI 3.0 co-simulation, no event mode)."""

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

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        nodes, structure = self.complete_xml(root, "instantiationToken", "Float64", lambda node: node)
        vrs = {node.get("name"): int(node.get("valueReference")) for node in nodes}
        outputs = [v for v in self.vars.values() if v.causality == Fmi3Causality.output]
        for v in outputs:
            SubElement(
                structure,
                "Output",
                valueReference=str(vrs[v.name]),
                dependencies=self.dependency_list(self.output_dependencies, v.name, vrs),
            )
        for v in outputs:
            SubElement(
                structure,
                "InitialUnknown",
                valueReference=str(vrs[v.name]),
                dependencies=self.dependency_list(self.initial_dependencies, v.name, vrs),
            )
        return root

    # -- fast scalar access (no per-call type checks) ------------------------------------
    get_float64 = FmiModel.real_getters

    @fmi_safe
    def set_float64(self, vrs, values):
        if vrs and vrs[0] == EXPERIMENT_VR:
            start, stop, tolerance = (None if v != v else v for v in values)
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
