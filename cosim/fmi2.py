"""One FMI 2.0 co-simulation FMU instance for the master: fmpy's FMU2Slave on
:class:`cosim.fmi.Instance`.

The log reaches the instance through fmpy's native logger proxy (it formats the printf-style
messages), which keeps one global target: every instance registers the same callback and is
told apart by its componentEnvironment (:meth:`cosim.fmi.Instance.log_environment`).
"""

from ctypes import byref, c_double, c_int, c_size_t, c_void_p

from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    calloc,
    free,
)

from .errors import Status, Terminated
from .fmi import Instance, dispatch_log, in_python

try:  # formats the printf-style messages of the FMU
    from fmpy.logging import addLoggerProxy
except ImportError:  # pragma: no cover - older fmpy
    addLoggerProxy = None

DISPATCH = fmi2CallbackLoggerTYPE(dispatch_log)
VALUES = [c_void_p, c_void_p, c_size_t, c_void_p]  # fmi2Get/Set<Type>(c, vrs, n, values)
TERMINATED = 3  # fmi2StatusKind fmi2Terminated
LAST_SUCCESSFUL_TIME = 2  # fmi2StatusKind fmi2LastSuccessfulTime


class Instance2(Instance):
    """An instantiated FMI 2.0 co-simulation FMU (see :class:`cosim.fmi.Instance`)."""

    version = "2.0"
    slave_class = FMU2Slave
    GET_REAL, SET_REAL = "fmi2GetReal", "fmi2SetReal"

    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        super().__init__(resolved_component, logging_on=logging_on, extractions=extractions)
        self.get_real = self.raw_function("fmi2GetReal", VALUES)
        self.set_real = self.raw_function("fmi2SetReal", VALUES)
        self.raw_do_step = self.raw_function(
            "fmi2DoStep", [c_void_p, c_double, c_double, c_int], hold_gil=in_python(self.md)
        )
        self.raw_do_step_args = ()
        self.terminate_flag = None  # fmi2Discard, then fmi2GetBooleanStatus (step_failed)
        self.do_step = self.raw_do_step

    def _instantiate(self, logging_on):
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = DISPATCH
        self._callbacks.componentEnvironment = self.log_environment()
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        if addLoggerProxy is not None:
            addLoggerProxy(byref(self._callbacks))
        self.call("fmi2Instantiate", None, self.fmu.instantiate, callbacks=self._callbacks, loggingOn=logging_on)

    # -- the life cycle, as the master drives it -------------------------------------------
    def setup_experiment(self, t0, t1, tolerance=None):
        self.call("fmi2SetupExperiment", t0, self.fmu.setupExperiment, tolerance=tolerance, startTime=t0, stopTime=t1)

    def enter_initialization_mode(self, t0):
        self.call("fmi2EnterInitializationMode", t0, self.fmu.enterInitializationMode)
        self.initialized = True

    def exit_initialization_mode(self, t0):
        self.call("fmi2ExitInitializationMode", t0, self.fmu.exitInitializationMode)

    def step_failed(self, status, time, step):
        """A doStep that did not return OK: fmi2Discard with fmi2Terminated raises
        :class:`Terminated` (the FMU ended the simulation), anything else a CosimError."""
        if status == Status.DISCARD:
            flag = c_int(0)
            try:
                asked = self.raw_status("fmi2GetBooleanStatus")(self.handle, TERMINATED, byref(flag))
            except AttributeError:
                asked = Status.ERROR
            if asked == Status.OK and flag.value:
                last = c_double(time)
                if self.raw_status("fmi2GetRealStatus")(self.handle, LAST_SUCCESSFUL_TIME, byref(last)) != Status.OK:
                    last = c_double(time)
                raise Terminated(self.name, time, last.value, list(self.log), step_size=step)
        self.fail("fmi2DoStep", status, time, f"step size {step!r}")

    def raw_status(self, name):
        fn = self._raw_fns.get(name)
        if fn is None:
            fn = self._raw_fns[name] = self.raw_function(name, [c_void_p, c_int, c_void_p])
        return fn

    # -- typed access used outside the hot loop ----------------------------------------
    def raw(self, name):
        """A raw ctypes function of the FMU's library (called like the hot-path ones)."""
        fn = self._raw_fns.get(name)
        if fn is None:
            fn = self._raw_fns[name] = self.raw_function(name, VALUES)
        return fn

    def typed_raw(self, typ, direction):
        """``(fn, ctype, function name)`` for reading ("get") or writing ("set") values of the
        row type ``typ``; ``fn(handle, vrs, n, buffer)`` returns the status."""
        kind = {"Real": "Real", "Boolean": "Boolean"}.get(typ, "Integer")  # Enumeration: Integer
        name = f"fmi2{direction.capitalize()}{kind}"
        return self.raw(name), (c_double if kind == "Real" else c_int), name

    def set_value(self, var, value, time=None):
        vr = [var.valueReference]
        f = {
            "Real": self.fmu.setReal,
            "Integer": self.fmu.setInteger,
            "Enumeration": self.fmu.setInteger,
            "Boolean": self.fmu.setBoolean,
            "String": self.fmu.setString,
        }[var.type]
        if var.type == "String":  # fmpy's setString encodes to UTF-8 itself
            value = value.decode("utf-8") if isinstance(value, bytes) else str(value)
        self.call(f"fmi2Set{var.type if var.type != 'Enumeration' else 'Integer'}", time, f, vr, [value])

    def get_value(self, var, time=None):
        vr = [var.valueReference]
        f = {
            "Real": self.fmu.getReal,
            "Integer": self.fmu.getInteger,
            "Enumeration": self.fmu.getInteger,
            "Boolean": self.fmu.getBoolean,
            "String": self.fmu.getString,
        }[var.type]
        value = self.call(f"fmi2Get{var.type if var.type != 'Enumeration' else 'Integer'}", time, f, vr)[0]
        if var.type == "String":
            return "" if value is None else value.decode("utf-8", "replace")
        return value

    def get_state(self, time):
        return self.call("fmi2GetFMUstate", time, self.fmu.getFMUstate)

    def set_state(self, state, time):
        self.call("fmi2SetFMUstate", time, self.fmu.setFMUstate, state)

    def free_state(self, state, time):
        self.call("fmi2FreeFMUstate", time, self.fmu.freeFMUstate, state)

    def _free_instance(self):
        self.fmu.fmi2FreeInstance(self.fmu.component)


__all__ = ["Instance2"]
