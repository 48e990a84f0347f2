"""The FMI 2.0 base of a slave class (pythonfmu 0.7.0): ``class Reactor(ReactorModel, Fmi2Model)``.

It maps the declarations of :class:`fmi_support.FmiModel` onto pythonfmu's variable classes,
names FMI 2.0's entry points, and completes what pythonfmu 0.7.0 leaves out of
modelDescription.xml (units, initial attributes, min/max, output dependencies, InitialUnknowns,
the GUID placeholder the build replaces by a content-derived one, no build date).
"""

import math
from xml.etree.ElementTree import SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from .fmi_support import FmiModel
from .fmi_unguarded import FAILED, entry_points

_TYPES = {"real": Real, "integer": Integer, "boolean": Boolean, "string": String}


class Fmi2Model(FmiModel, Fmi2Slave):
    """FmiModel on pythonfmu 0.7.0 (FMI 2.0 co-simulation)."""

    REAL, INTEGER = Real, Integer
    CAUSALITY, VARIABILITY, INITIAL, ERROR = Fmi2Causality, Fmi2Variability, Fmi2Initial, Fmi2Status.error
    GETS = {"get_real": math.nan, "get_integer": 0, "get_boolean": False, "get_string": ""}
    KINDS = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String"}
    TYPES = _TYPES
    DISCARDED = FAILED  # the state after a discarded step (fmi_unguarded.Rules)
    REAL_GET = "get_real"
    CALLS = entry_points("fmi2", {t: t.capitalize() for t in _TYPES}, "FMUstate")
    BINARIES = "linux64"
    DEFAULT_EXPERIMENT = DefaultExperiment
    DESERIALIZE = "fmi2DeSerializeFMUstate"

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        nodes, structure = self.complete_xml(root, "guid", "Real", lambda node: node[0])
        index = {node.get("name"): pos for pos, node in enumerate(nodes, start=1)}
        outputs = [v for v in self.vars.values() if v.causality == Fmi2Causality.output]
        if outputs:
            node = SubElement(structure, "Outputs")
            for v in outputs:
                SubElement(
                    node,
                    "Unknown",
                    index=str(index[v.name]),
                    dependencies=self.dependency_list(self.output_dependencies, v.name, index),
                )
            node = SubElement(structure, "InitialUnknowns")
            for v in outputs:
                SubElement(
                    node,
                    "Unknown",
                    index=str(index[v.name]),
                    dependencies=self.dependency_list(self.initial_dependencies, v.name, index),
                )
        return root

    # fast scalar access (no per-call type checks, no frame in between)
    get_real = FmiModel.real_getters
    set_real = FmiModel.real_setters
