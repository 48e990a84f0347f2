"""One FMI 3.0 co-simulation FMU instance for the master: fmpy's FMU3Slave on
:class:`cosim.fmi.Instance`, behind the same methods as :class:`cosim.fmi2.Instance2`.

What differs from FMI 2.0, and how it is kept behind the same methods:

* no fmi2SetupExperiment: :meth:`Instance3.setup_experiment` keeps the experiment, and
  :meth:`Instance3.enter_initialization_mode` passes it to fmi3EnterInitializationMode;
* fmi3DoStep returns terminateSimulation and lastSuccessfulTime through pointers:
  :attr:`Instance3.do_step` is a small function with the FMI 2.0 signature
  ``do_step(handle, t, h, noSetFMUStatePriorToCurrentPoint) -> status`` that reports a
  requested termination as DISCARD, so that the step loops call
  :meth:`Instance3.step_failed`, which raises :class:`cosim.errors.Terminated` with the
  lastSuccessfulTime the FMU returned; the generated step loop calls fmi3DoStep itself
  (``raw_do_step`` with ``raw_do_step_args``) and reads ``terminate_flag``;
* the raw get/set functions take an extra ``nValues`` (:meth:`Instance3.value_args`, which the
  generated loop passes; arrays are not exchanged, so there nValues = nValueReferences);
* the log callback gets the formatted message (no printf arguments) and no component
  environment we could choose: each instance gets its own callback that appends to its log.

The instance is created with eventModeUsed when the FMU declares hasEventMode (``event_mode``),
with earlyReturnAllowed when it declares canReturnEarlyAfterIntermediateUpdate and the run takes
early returns (``early_return``: the fixed-step loop, :mod:`cosim.early_return`), and without an
intermediate-update callback; :func:`cosim.system.check` refuses FMUs that need clocks.
"""

import ctypes
from ctypes import c_bool, c_double, c_float, c_size_t, c_void_p

from fmpy.fmi3 import FMU3Slave

from .errors import Status, Terminated
from .fmi import MAX_EVENT_ITERATIONS, Instance, in_python, log_line

CTYPES = {
    "Float64": c_double,
    "Float32": c_float,
    "Int8": ctypes.c_int8,
    "UInt8": ctypes.c_uint8,
    "Int16": ctypes.c_int16,
    "UInt16": ctypes.c_uint16,
    "Int32": ctypes.c_int32,
    "UInt32": ctypes.c_uint32,
    "Int64": ctypes.c_int64,
    "UInt64": ctypes.c_uint64,
    "Boolean": c_bool,
}
VALUES = [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t]  # fmi3Get/Set<Type>(c, vrs, n, values, nValues)


class Instance3(Instance):
    """An instantiated FMI 3.0 co-simulation FMU (see the module's docstring and
    :class:`cosim.fmi.Instance`)."""

    version = "3.0"
    slave_class = FMU3Slave
    GET_REAL, SET_REAL = "fmi3GetFloat64", "fmi3SetFloat64"

    def __init__(self, resolved_component, *, logging_on=True, extractions=None, event_mode=True, early_return=False):
        self._experiment = (None, None, None)
        cs = resolved_component.model_description.coSimulation
        self.event_mode = event_mode and bool(getattr(cs, "hasEventMode", False))  # eventModeUsed
        # earlyReturnAllowed
        self.early_return = early_return and bool(getattr(cs, "canReturnEarlyAfterIntermediateUpdate", False))
        super().__init__(resolved_component, logging_on=logging_on, extractions=extractions)
        self.get_real = self.raw_function("fmi3GetFloat64", VALUES)
        self.set_real = self.raw_function("fmi3SetFloat64", VALUES)
        # the four out-arguments are passed as addresses (c_void_p): about 1.3 us a call less
        # than ctypes pointer objects (measured)
        step = self.raw_function(
            "fmi3DoStep",
            [c_void_p, c_double, c_double, c_bool, c_void_p, c_void_p, c_void_p, c_void_p],
            hold_gil=in_python(self.md),
        )
        self.event_flag = None  # eventHandlingNeeded, when event mode is used (see handle_event)
        self.events = 0
        self._event = c_bool(False)
        self._terminate = c_bool(False)
        self._early = c_bool(False)
        self._last = c_double(0.0)
        pe, pt, pr, pl = (ctypes.addressof(x) for x in (self._event, self._terminate, self._early, self._last))
        flag = self._terminate
        self.raw_do_step = step  # for the generated loop: step(handle, t, h, 1, *args)
        self.raw_do_step_args = (pe, pt, pr, pl)
        self.terminate_flag = flag
        self.early_flag = self._early if self.early_return else None  # earlyReturn (cosim.early_return)
        self.last_time = self._last  # lastSuccessfulTime

        event, early = self._event, self._early
        if self.event_mode:
            self.event_flag = event

        def do_step(handle, t, h, no_set_prior):
            """fmi3DoStep with the FMI 2.0 signature; terminateSimulation -> DISCARD; an event
            the FMU asks for handled at the end of the step (never an early return: only the
            fixed-step loop takes them, cosim.early_return)."""
            status = step(handle, t, h, no_set_prior, pe, pt, pr, pl)
            if flag.value and status < Status.DISCARD:
                return Status.DISCARD
            if early.value and status <= Status.WARNING:
                self.fail("fmi3DoStep", Status.ERROR, t, f"returned early at {self._last.value!r} (not taken here)")
            if event.value and status <= Status.WARNING:
                self.handle_event(t, h)
            return status

        self.do_step = do_step

    def _instantiate(self, logging_on):
        log = self.log

        def log_message(env, status, category, message):
            log.append(log_line(category, message))

        self.call(
            "fmi3InstantiateCoSimulation",
            None,
            self.fmu.instantiate,
            loggingOn=logging_on,
            eventModeUsed=self.event_mode,
            earlyReturnAllowed=self.early_return,
            logMessage=log_message,
        )

    def value_args(self, n):
        """fmi3Get/SetFloat64 take nValues after the values (= n: arrays are not exchanged)."""
        return (n,)

    # -- the life cycle --------------------------------------------------------------------
    def setup_experiment(self, t0, t1, tolerance=None):
        """FMI 3.0 has no fmi2SetupExperiment: kept for :meth:`enter_initialization_mode`."""
        self._experiment = (t0, t1, tolerance)

    def enter_initialization_mode(self, t0):
        start, stop, tolerance = self._experiment
        self.call(
            "fmi3EnterInitializationMode",
            t0,
            self.fmu.enterInitializationMode,
            tolerance=tolerance,
            startTime=t0 if start is None else start,
            stopTime=stop,
        )
        self.initialized = True

    def exit_initialization_mode(self, t0):
        """With event mode used the FMU is in Event Mode then: the initial event iteration and
        Step Mode follow."""
        self.call("fmi3ExitInitializationMode", t0, self.fmu.exitInitializationMode)
        if self.event_mode:
            self._update_and_step_mode(t0, 0.0)

    def step_failed(self, status, time, step):
        """terminateSimulation (with any status below error) raises :class:`Terminated` with
        the lastSuccessfulTime fmi3DoStep returned; anything else a CosimError."""
        if self._terminate.value and status <= Status.DISCARD:
            self._terminate.value = False
            raise Terminated(
                self.name,
                time,
                self._last.value,
                list(self.log),
                step_size=step,
                how="fmi3DoStep set terminateSimulation",
            )
        self.fail("fmi3DoStep", status, time, f"step size {step!r}")

    def handle_event(self, t, h):
        """After the step from ``t`` of size ``h`` that set eventHandlingNeeded (event mode
        used: the FMU declares hasEventMode): event mode, fmi3UpdateDiscreteStates until no
        update is needed, step mode again (FMI 3.0.2 4.2.4); terminateSimulation raises
        :class:`Terminated` (the row at the step's end is kept, as for fmi3DoStep's)."""
        self._event.value = False
        self.events += 1
        self.call("fmi3EnterEventMode", t + h, self.fmu.enterEventMode)
        self._update_and_step_mode(t, h)

    def _update_and_step_mode(self, t, h):
        at = t + h
        for _ in range(MAX_EVENT_ITERATIONS):
            need, terminate, *_ = self.call("fmi3UpdateDiscreteStates", at, self.fmu.updateDiscreteStates)
            if terminate:
                how = "fmi3UpdateDiscreteStates set terminateSimulation"
                raise Terminated(self.name, t, at, list(self.log), step_size=h or None, how=how)
            if not need:
                break
        else:
            rounds = MAX_EVENT_ITERATIONS
            self.fail("fmi3UpdateDiscreteStates", Status.ERROR, at, f"still needs an update after {rounds} rounds")
        self.call("fmi3EnterStepMode", at, self.fmu.enterStepMode)

    # -- typed access ----------------------------------------------------------------------
    def raw(self, name):
        """A raw fmi3Get/Set<Type> function, called with the FMI 2.0 signature
        ``fn(handle, vrs, n, values)`` (nValues = n)."""
        fn = self._raw_fns.get(name)
        if fn is None:
            f = self.raw_function(name, VALUES)

            def fn(handle, vrs, n, values, _f=f):
                return _f(handle, vrs, n, values, n)

            self._raw_fns[name] = fn
        return fn

    def typed_raw(self, typ, direction):
        name = f"fmi3{direction.capitalize()}{typ}"
        return self.raw(name), CTYPES[typ], name

    def _fmpy_type(self, var):
        return "Int64" if var.type == "Enumeration" else var.type

    def set_value(self, var, value, time=None):
        typ = self._fmpy_type(var)
        if typ == "String":
            value = value.decode("utf-8") if isinstance(value, bytes) else str(value)
        elif typ in ("Float64", "Float32"):
            value = float(value)
        elif typ == "Boolean":
            value = bool(value)
        else:
            value = int(value)
        self.call(f"fmi3Set{typ}", time, getattr(self.fmu, f"set{typ}"), [var.valueReference], [value])

    def get_value(self, var, time=None):
        typ = self._fmpy_type(var)
        if typ == "String":
            buf = (ctypes.c_char_p * 1)()
            vr = (ctypes.c_uint * 1)(var.valueReference)
            status = self.raw("fmi3GetString")(self.handle, vr, 1, buf)
            if status > Status.WARNING:
                self.fail("fmi3GetString", status, time)
            return "" if buf[0] is None else buf[0].decode("utf-8", "replace")
        return self.call(f"fmi3Get{typ}", time, getattr(self.fmu, f"get{typ}"), [var.valueReference])[0]

    def get_values(self, var, n, time=None):
        """The ``n`` values of an array variable (row-major)."""
        typ = self._fmpy_type(var)
        values = self.call(f"fmi3Get{typ}", time, getattr(self.fmu, f"get{typ}"), [var.valueReference], nValues=n)
        if typ == "String":
            return ["" if v is None else v for v in values]
        return values

    def get_state(self, time):
        return self.call("fmi3GetFMUState", time, self.fmu.getFMUState)

    def set_state(self, state, time):
        self.call("fmi3SetFMUState", time, self.fmu.setFMUState, state)

    def free_state(self, state, time):
        self.call("fmi3FreeFMUState", time, self.fmu.freeFMUState, state)

    def _free_instance(self):
        self.fmu.fmi3FreeInstance(self.fmu.component)


__all__ = ["Instance3", "CTYPES"]
