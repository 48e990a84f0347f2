"""One FMI 3.0 co-simulation FMU instance for the master: fmpy's FMU3Slave behind the methods
of :class:`cosim.fmi.Instance`.

What differs from FMI 2.0, and how it is kept behind the same methods:

* no fmi2SetupExperiment: :meth:`Instance3.setup_experiment` keeps the experiment, and
  :meth:`Instance3.enter_initialization_mode` passes it to fmi3EnterInitializationMode;
* fmi3DoStep returns terminateSimulation and lastSuccessfulTime through pointers:
  :attr:`Instance3.do_step` is a small function with the FMI 2.0 signature
  ``do_step(handle, t, h, noSetFMUStatePriorToCurrentPoint) -> status`` that reports a
  requested termination as status 2 (discard), so that the step loops call
  :meth:`Instance3.step_failed`, which raises :class:`cosim.errors.Terminated` with the
  lastSuccessfulTime the FMU returned;
* the raw get/set functions take an extra ``nValues`` (``fmi3 = True`` tells the generated
  loop to pass it; arrays are not exchanged, so there nValues = nValueReferences);
* the log callback gets the formatted message (no printf arguments) and no component
  environment we could choose: each instance gets its own callback that appends to its log.

The instance is created with eventModeUsed = False and earlyReturnAllowed = False and without
an intermediate-update callback; :func:`cosim.system.check` refuses FMUs that would need any of
those (clocks).
"""
import ctypes
from ctypes import c_bool, c_double, c_float, c_int, c_size_t, c_void_p

import fmpy
from fmpy.fmi3 import FMU3Slave

from . import fmi as _fmi
from .errors import CosimError, Terminated

CTYPES = {"Float64": c_double, "Float32": c_float, "Int8": ctypes.c_int8, "UInt8": ctypes.c_uint8,
          "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16, "Int32": ctypes.c_int32,
          "UInt32": ctypes.c_uint32, "Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64,
          "Boolean": c_bool}
_STATUS_NAMES = ["OK", "Warning", "Discard", "Error", "Fatal"]


def _raw3(dll, name, argtypes, hold_gil=True):
    return _fmi.raw_call(dll, name, argtypes, hold_gil)      # (one rule: cosim.fmi)


class Instance3(_fmi.Instance):
    """An instantiated FMI 3.0 co-simulation FMU (see the module's docstring)."""

    fmi3 = True
    version = "3.0"

    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        rc = resolved_component
        self.name = rc.name
        self.md = rc.model_description
        self.log = _fmi.collections.deque(maxlen=_fmi.LOG_LINES)
        self.initialized = False
        self.fatal = False
        self.fmu = None
        self._env = None
        self._fmu_path = rc.fmu
        self._extractions = extractions
        self._experiment = (None, None, None)
        self.unzip_dir = extractions.acquire(rc.fmu) if extractions is not None else _fmi.extract_fmu(rc.fmu)
        log = self.log

        def log_message(env, status, category, message):
            cat = category.decode("utf-8", "replace") if isinstance(category, bytes) else str(category)
            text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            log.append(f"[{cat}] {text}")

        try:
            cwd = _fmi.os.getcwd()
            try:
                self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                                     modelIdentifier=self.md.coSimulation.modelIdentifier,
                                     instanceName=rc.name)
            except Exception as exc:     # fmpy raises plain exceptions when the library fails
                _fmi.os.chdir(cwd)
                raise CosimError(rc.name, "load", 3, None, [],
                                 f"cannot load the binary of {rc.fmu.name} for platform {fmpy.platform}: "
                                 f"{str(exc).strip() or type(exc).__name__}") from None
            self.call("fmi3InstantiateCoSimulation", None, self.fmu.instantiate, loggingOn=logging_on,
                      eventModeUsed=False, earlyReturnAllowed=False, logMessage=log_message)
        except BaseException:
            self.close()
            raise
        dll = self.fmu.dll
        self._library = dll._name
        _fmi._LIBRARY_USERS[self._library] += 1
        self.handle = c_void_p(self.fmu.component)
        self._raw_fns = {}
        values = [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t]
        self.get_real = _raw3(dll, "fmi3GetFloat64", values)
        self.set_real = _raw3(dll, "fmi3SetFloat64", values)
        # the four out-arguments are passed as addresses (c_void_p): about 1.3 us a call less
        # than ctypes pointer objects (measured)
        step = _raw3(dll, "fmi3DoStep", [c_void_p, c_double, c_double, c_bool, c_void_p, c_void_p,
                                         c_void_p, c_void_p], hold_gil=_fmi.in_python(self.md))
        self._event = c_bool(False)
        self._terminate = c_bool(False)
        self._early = c_bool(False)
        self._last = c_double(0.0)
        pe, pt, pr, pl = (ctypes.addressof(x) for x in (self._event, self._terminate, self._early, self._last))
        flag = self._terminate
        self.raw_do_step = step                  # for the generated loop: step(handle, t, h, 1, *args)
        self.raw_do_step_args = (pe, pt, pr, pl)
        self.terminate_flag = flag

        def do_step(handle, t, h, no_set_prior):
            """fmi3DoStep with the FMI 2.0 signature; terminateSimulation -> status 2."""
            status = step(handle, t, h, no_set_prior, pe, pt, pr, pl)
            if flag.value and status < 2:
                return 2
            return status

        self.do_step = do_step

    # -- the life cycle --------------------------------------------------------------------
    def setup_experiment(self, t0, t1, tolerance=None):
        """FMI 3.0 has no fmi2SetupExperiment: kept for :meth:`enter_initialization_mode`."""
        self._experiment = (t0, t1, tolerance)

    def enter_initialization_mode(self, t0):
        start, stop, tolerance = self._experiment
        self.call("fmi3EnterInitializationMode", t0, self.fmu.enterInitializationMode,
                  tolerance=tolerance, startTime=t0 if start is None else start, stopTime=stop)
        self.initialized = True

    def exit_initialization_mode(self, t0):
        self.call("fmi3ExitInitializationMode", t0, self.fmu.exitInitializationMode)

    def step_failed(self, status, time, step):
        """terminateSimulation (with any status below error) raises :class:`Terminated` with
        the lastSuccessfulTime fmi3DoStep returned; anything else a CosimError."""
        if self._terminate.value and status <= 2:
            self._terminate.value = False
            raise Terminated(self.name, time, self._last.value, list(self.log), step_size=step,
                             how="fmi3DoStep set terminateSimulation")
        self.fail("fmi3DoStep", status, time, f"step size {step!r}")

    # -- typed access ----------------------------------------------------------------------
    def raw(self, name):
        """A raw fmi3Get/Set<Type> function, called with the FMI 2.0 signature
        ``fn(handle, vrs, n, values)`` (nValues = n)."""
        fn = self._raw_fns.get(name)
        if fn is None:
            f = _raw3(self.fmu.dll, name, [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])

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
            if status > 1:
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
