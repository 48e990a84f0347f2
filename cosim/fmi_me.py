"""Model Exchange instances (issue 29): an FMU instantiated as ModelExchange, on the same seam
as the co-simulation instances (:class:`cosim.fmi.Instance`): :class:`Model2` (fmpy's
FMU2Model) and :class:`Model3` (FMU3Model). They keep the life cycle and the typed access of
:class:`cosim.fmi2.Instance2` / :class:`cosim.fmi3.Instance3` (setup_experiment, enter/exit
initialization, get/set values, close) and add what an integrator needs, as raw calls on
pointers to doubles (a ctypes ``POINTER(c_double)`` or an address): :meth:`set_time`,
:meth:`get_states`, :meth:`set_states`, :meth:`get_derivatives`, :meth:`get_nominals`,
:meth:`get_event_indicators`, :meth:`enter_event_mode`, :meth:`enter_continuous_time_mode`,
:meth:`update_discrete_states` (an :class:`EventUpdate`), :meth:`completed_integrator_step`.
A status above WARNING is a :class:`cosim.errors.CosimError`
naming the function. No fmi2DoStep / fmi3DoStep is bound: an ME-only library need not have it.
"""

from ctypes import byref, c_bool, c_double, c_int, c_size_t, c_void_p
from typing import NamedTuple

from fmpy.fmi2 import FMU2Model, fmi2EventInfo
from fmpy.fmi3 import FMU3Model

from .errors import Status
from .fmi import Instance
from .fmi2 import VALUES as VALUES2
from .fmi2 import Instance2
from .fmi3 import VALUES as VALUES3
from .fmi3 import Instance3
from .fmi import log_line

ARRAY = [c_void_p, c_void_p, c_size_t]  # fmi2/3{Get,Set}ContinuousStates(c, x, nx) and alike


class EventUpdate(NamedTuple):
    """What one fmi2NewDiscreteStates / fmi3UpdateDiscreteStates said."""

    again: bool  # newDiscreteStatesNeeded / discreteStatesNeedUpdate: iterate once more
    terminate: bool  # terminateSimulation
    values_changed: bool  # valuesOfContinuousStatesChanged: the integrator re-reads the states
    nominals_changed: bool  # nominalsOfContinuousStatesChanged
    next_time: float | None  # nextEventTime when defined


class _ModelExchange:
    """The ME calls of both versions; ``PREFIX`` is "fmi2" or "fmi3", ``DERIVATIVES`` the name
    of the derivatives function."""

    PREFIX = ""
    DERIVATIVES = ""
    interface = "modelExchange"
    event_mode = False  # (co-simulation's event mode: Instance3.exit_initialization_mode asks)
    event_flag = None

    def _bind_me(self):
        p = self.PREFIX
        self._set_time = self.raw_function(f"{p}SetTime", [c_void_p, c_double])
        self._arrays = {
            name: self.raw_function(name, ARRAY)
            for name in (
                f"{p}GetContinuousStates",
                f"{p}SetContinuousStates",
                self.DERIVATIVES,
                f"{p}GetNominalsOfContinuousStates",
                f"{p}GetEventIndicators",
            )
        }
        self._mode = self.raw_function(f"{p}EnterContinuousTimeMode", [c_void_p])
        self._event_mode = self.raw_function(f"{p}EnterEventMode", [c_void_p])
        self._completed = self.raw_function(f"{p}CompletedIntegratorStep", [c_void_p, c_int, c_void_p, c_void_p])
        self.time = None
        event, terminate = c_int(0), c_int(0)
        self._step_flags = (event, terminate, byref(event), byref(terminate))

    def _checked(self, name, status):
        if status > Status.WARNING:
            self.fail(name, status, self.time)

    def _array(self, name, pointer, n):
        self._checked(name, self._arrays[name](self.handle, pointer, n))

    def raw_rhs(self):
        """The raw ``(set_time, set_states, get_derivatives, get_event_indicators)`` of a
        right-hand side and a root function, each ``fn(handle, ...) -> status``."""
        a, p = self._arrays, self.PREFIX
        return self._set_time, a[f"{p}SetContinuousStates"], a[self.DERIVATIVES], a[f"{p}GetEventIndicators"]

    def set_time(self, t):
        self.time = t
        self._checked(f"{self.PREFIX}SetTime", self._set_time(self.handle, t))

    def get_states(self, pointer, n):
        self._array(f"{self.PREFIX}GetContinuousStates", pointer, n)

    def set_states(self, pointer, n):
        self._array(f"{self.PREFIX}SetContinuousStates", pointer, n)

    def get_derivatives(self, pointer, n):
        self._array(self.DERIVATIVES, pointer, n)

    def get_nominals(self, pointer, n):
        self._array(f"{self.PREFIX}GetNominalsOfContinuousStates", pointer, n)

    def get_event_indicators(self, pointer, n):
        self._array(f"{self.PREFIX}GetEventIndicators", pointer, n)

    def enter_event_mode(self):
        self._checked(f"{self.PREFIX}EnterEventMode", self._event_mode(self.handle))

    def enter_continuous_time_mode(self):
        self._checked(f"{self.PREFIX}EnterContinuousTimeMode", self._mode(self.handle))

    def completed_integrator_step(self):
        """``(enter_event_mode, terminate_simulation)`` after an accepted integrator step."""
        event, terminate, pe, pt = self._step_flags
        status = self._completed(self.handle, 1, pe, pt)
        if status > Status.WARNING:
            self.fail(f"{self.PREFIX}CompletedIntegratorStep", status, self.time)
        return bool(event.value), bool(terminate.value)


class Model2(_ModelExchange, Instance2):
    """An FMI 2.0 FMU instantiated as ModelExchange."""

    slave_class = FMU2Model
    PREFIX = "fmi2"
    DERIVATIVES = "fmi2GetDerivatives"
    UPDATE = "fmi2NewDiscreteStates"

    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        Instance.__init__(self, resolved_component, logging_on=logging_on, extractions=extractions)
        self.get_real = self.raw_function("fmi2GetReal", VALUES2)
        self.set_real = self.raw_function("fmi2SetReal", VALUES2)
        self._bind_me()
        self._event_info = fmi2EventInfo()
        self._new_states = self.raw_function("fmi2NewDiscreteStates", [c_void_p, c_void_p])

    def update_discrete_states(self):
        """fmi2NewDiscreteStates once: an :class:`EventUpdate`."""
        info = self._event_info
        self._checked("fmi2NewDiscreteStates", self._new_states(self.handle, byref(info)))
        return EventUpdate(
            bool(info.newDiscreteStatesNeeded),
            bool(info.terminateSimulation),
            bool(info.valuesOfContinuousStatesChanged),
            bool(info.nominalsOfContinuousStatesChanged),
            info.nextEventTime if info.nextEventTimeDefined else None,
        )


class Model3(_ModelExchange, Instance3):
    """An FMI 3.0 FMU instantiated as ModelExchange (fmi3InstantiateModelExchange)."""

    slave_class = FMU3Model
    PREFIX = "fmi3"
    DERIVATIVES = "fmi3GetContinuousStateDerivatives"
    UPDATE = "fmi3UpdateDiscreteStates"

    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        self._experiment = (None, None, None)
        Instance.__init__(self, resolved_component, logging_on=logging_on, extractions=extractions)
        self.get_real = self.raw_function("fmi3GetFloat64", VALUES3)
        self.set_real = self.raw_function("fmi3SetFloat64", VALUES3)
        self._bind_me()
        self._flags = [c_bool(False) for _ in range(5)]
        self._next = c_double(0.0)
        self._update = self.raw_function("fmi3UpdateDiscreteStates", [c_void_p] * 7)

    def _instantiate(self, logging_on):
        log = self.log

        def log_message(env, status, category, message):
            log.append(log_line(category, message))

        self.call(
            "fmi3InstantiateModelExchange", None, self.fmu.instantiate, loggingOn=logging_on, logMessage=log_message
        )

    def update_discrete_states(self):
        """fmi3UpdateDiscreteStates once: an :class:`EventUpdate`."""
        need, terminate, nominals, values, defined = self._flags
        args = [byref(f) for f in self._flags] + [byref(self._next)]
        self._checked("fmi3UpdateDiscreteStates", self._update(self.handle, *args))
        nxt = self._next.value if defined.value else None
        return EventUpdate(bool(need.value), bool(terminate.value), bool(values.value), bool(nominals.value), nxt)


def model_class(model_description):
    """The ME instance class of an FMU of this model description."""
    from .fmitypes import is_fmi3

    return Model3 if is_fmi3(model_description) else Model2


__all__ = ["EventUpdate", "Model2", "Model3", "model_class"]
