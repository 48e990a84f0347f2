"""One FMU run alone, as fmpy's ``simulate_fmu`` runs it: a one-component :class:`System`.

``cosim.load_system("X.fmu")`` and ``cosim.simulate("X.fmu")`` come here. The System has one
component (named by the file's stem) and no connections; what makes it a *single FMU* is its
``single`` record (:class:`SingleFMU`), which :func:`cosim.system.check` consults for three
things:

* **plain names**: parameters, recorded variables and result columns are the FMU's own
  variable names (``h``, ``v``), not ``BouncingBall.h`` (systems keep ``comp.var``);
* **what is recorded**: the variables fmpy records by default (:func:`default_outputs`: the
  outputs), beside those given with ``record=``;
* **the experiment**: the FMU's ``<DefaultExperiment>``, completed the way fmpy completes it
  (:meth:`SingleFMU.start_time`, :meth:`SingleFMU.stop_time`, :meth:`SingleFMU.step_size`);
  its ``tolerance`` goes to ``fmi2SetupExperiment`` (``System.tolerance``).

Nothing here depends on the FMI version: an FMI 3.0 FMU goes the same way, as far as the
rest of the master runs it (``check`` decides which versions it takes).
"""

import math
from dataclasses import dataclass
from pathlib import Path

from .fmitypes import UNSUPPORTED3
from .errors import SystemDescriptionError
from .files import model_description
from .system import Component, System, variable_unit

MAX_AUTO_STEPS = 1000  # fmpy doubles a fixedInternalStepSize until at most this many steps
MAX_DEFAULT_VARIABLES = 5  # fmpy's fallback when an FMU has no outputs


@dataclass(frozen=True)
class DefaultExperiment:
    """An FMU's ``<DefaultExperiment>`` as declared: None where an attribute is absent (or
    the whole element is)."""

    start_time: float | None = None
    stop_time: float | None = None
    step_size: float | None = None
    tolerance: float | None = None


@dataclass(frozen=True)
class Variable:
    """One model variable as ``info`` lists it (all text as declared; None: not given)."""

    name: str
    type: str
    causality: str
    variability: str
    start: str | None = None
    unit: str | None = None
    description: str | None = None


@dataclass(frozen=True)
class SingleFMU:
    """What makes a System a single FMU (``System.single``).

    ``outputs`` are the variables recorded by default; ``fixed_internal_step_size`` is the
    co-simulation's ``fixedInternalStepSize`` (FMI 2.0), which fmpy prefers when the
    DefaultExperiment has no stepSize."""

    component: str
    fmu: Path
    fmi_version: str
    experiment: DefaultExperiment
    outputs: tuple = ()
    fixed_internal_step_size: float | None = None
    variables: tuple = ()  # (Variable, ...) in the model description's order

    def start_time(self):
        """The DefaultExperiment's startTime, else 0 (fmpy)."""
        e = self.experiment.start_time
        return 0.0 if e is None else e

    def stop_time(self, start_time):
        """The DefaultExperiment's stopTime, else ``start_time + 1`` (fmpy)."""
        e = self.experiment.stop_time
        return start_time + 1.0 if e is None else e

    def step_size(self, start_time, stop_time):
        """The communication step: the DefaultExperiment's stepSize as declared; without one,
        what fmpy's ``simulate_fmu`` takes for a co-simulation (its ``output_interval``): the
        ``fixedInternalStepSize``, doubled while the run would have more than 1000 steps, else
        ``fmpy.util.auto_interval(stop - start)``, a round number giving 500 to 1000 steps
        (e.g. 4e-3 for 2 s). (With a declared stepSize fmpy also prefers a
        fixedInternalStepSize, and doubles either while there are more than 1000 steps; here a
        declared stepSize is taken as it is.)"""
        if self.experiment.step_size is not None:
            return self.experiment.step_size
        span = stop_time - start_time
        if self.fixed_internal_step_size is not None:
            h = self.fixed_internal_step_size
            while span / h > MAX_AUTO_STEPS:
                h *= 2
            return h
        from fmpy.util import auto_interval

        if not (math.isfinite(span) and span > 0):
            return None  # check() refuses the experiment itself
        return float(auto_interval(span))

    def step_origin(self):
        """Where :meth:`step_size` comes from, in words."""
        if self.experiment.step_size is not None:
            return "DefaultExperiment stepSize"
        if self.fixed_internal_step_size is not None:
            return "fixedInternalStepSize, doubled to at most 1000 steps (as fmpy)"
        return "none declared: fmpy's auto_interval, 500 to 1000 steps"


def _float(value, what, label):
    if value is None:
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SystemDescriptionError(f"{label}: DefaultExperiment", f"{what} = {value!r} is not a number") from None
    if math.isnan(x):
        raise SystemDescriptionError(f"{label}: DefaultExperiment", f"{what} = {value!r} is not a number")
    return x


def default_experiment(model_description, label="FMU"):
    """The :class:`DefaultExperiment` of an fmpy model description."""
    e = model_description.defaultExperiment
    if e is None:
        return DefaultExperiment()
    return DefaultExperiment(
        *(_float(getattr(e, a, None), a, label) for a in ("startTime", "stopTime", "stepSize", "tolerance"))
    )


def default_outputs(model_description):
    """The names fmpy's ``simulate_fmu`` records when it is given no ``output`` list (its
    ``_get_output_variables``): every output; without outputs, the first 5 continuous states
    (the variables whose derivatives the model structure lists); without those, the first 5
    variables. (fmpy's third choice, variables of variability "local", never matches: "local"
    is a causality.) ``time`` is left out, as fmpy's Recorder does; unlike fmpy (FMI 2.0) String
    outputs are recorded too; FMI 3.0 Binary and Clock variables, which the master does not
    exchange, are left out (:func:`load_fmu` lists them as warnings)."""
    variables = [v for v in model_description.modelVariables if v.name != "time" and v.type not in UNSUPPORTED3]
    outputs = [v.name for v in variables if v.causality == "output"]
    if outputs:
        return tuple(outputs)
    states = []
    for d in getattr(model_description, "derivatives", None) or ():
        state = getattr(d.variable, "derivative", None)
        if state is not None and state.name != "time" and state.name not in states:
            states.append(state.name)
    if states:
        return tuple(states[:MAX_DEFAULT_VARIABLES])
    return tuple(v.name for v in variables[:MAX_DEFAULT_VARIABLES])


def _text(value):
    if value is None:
        return None
    text = str(value)
    return text if text != "" else None


def _variables(model_description):
    return tuple(
        Variable(
            v.name,
            v.type,
            v.causality or "local",
            v.variability or "continuous",
            _text(v.start),
            _text(variable_unit(v)),
            _text(v.description),
        )
        for v in model_description.modelVariables
    )


def component_name(path):
    name = path.stem
    if not name or name.startswith(".") or name.endswith(".") or ".." in name:
        return "fmu"
    return name


def read_fmu(path, limits=None):
    """The model description of an ``.fmu`` file, or a :class:`SystemDescriptionError` naming
    the file and saying what is wrong with it (missing, a folder, over the archive ``limits``,
    not a readable FMU: fmpy's own words)."""
    path = Path(path)
    if path.is_dir():
        extracted = (path / "modelDescription.xml").is_file()
        raise SystemDescriptionError(
            f"FMU {str(path)!r}",
            "is a folder, not an .fmu file" + (" (an extracted FMU: give the .fmu archive)" if extracted else ""),
        )
    if not path.is_file():
        raise SystemDescriptionError(f"FMU {str(path)!r}", "does not exist")
    try:
        return model_description(path, limits)
    except SystemDescriptionError:
        raise
    except Exception as exc:  # fmpy raises plain exceptions for broken archives
        raise SystemDescriptionError(path.name, f"is not a readable FMU: {_one_line(exc)}") from None


def _one_line(exc):
    """fmpy's message as one line: its schema errors (one per line, "- ERROR ...") joined by "; "."""
    lines = [line.strip().removeprefix("- ") for line in str(exc).splitlines() if line.strip()]
    if not lines:
        return type(exc).__name__
    head, rest = lines[0], lines[1:]
    return head + (" " if head.endswith(":") else "; ") + "; ".join(rest) if rest else head


def load_fmu(path, limits=None):
    """A one-component :class:`System` for the FMU at ``path`` (see the module's text), read
    within the archive ``limits`` (a :class:`cosim.files.ArchiveLimits`; None: the defaults)."""
    path = Path(path)
    md = read_fmu(path, limits)
    label = path.name
    experiment = default_experiment(md, label)
    cs = getattr(md, "coSimulation", None)
    fixed = _float(getattr(cs, "fixedInternalStepSize", None), "fixedInternalStepSize", label)
    name = component_name(path)
    single = SingleFMU(
        name,
        path,
        md.fmiVersion,
        experiment,
        default_outputs(md),
        fixed if fixed is not None and fixed > 0 else None,
        _variables(md),
    )
    system = System(
        [Component(name, path)],
        name=name,
        start_time=single.start_time(),
        stop_time=experiment.stop_time,
        step_size=experiment.step_size,
        source=path,
        tolerance=experiment.tolerance,
        single=single,
        archive_limits=limits,
    )
    for v in md.modelVariables:
        if v.causality == "output" and v.type in UNSUPPORTED3:
            system.warnings.append(f"{label}: output {v.name} is not recorded: {UNSUPPORTED3[v.type]}")
    return system
