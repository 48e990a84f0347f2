"""A raw FMI 3.0 co-simulation host over ctypes for the tests of the FMI 3.0 guard
(build_scripts/cstr_cosim/fmu_build/guard/fmi3_guard.c): every function with explicit arguments, the log captured,
nothing of fmpy's checking in between. The FMI 3.0 counterpart of guard_harness.py."""

import ctypes
import math
from ctypes import CFUNCTYPE, POINTER, byref, c_bool, c_char_p, c_double, c_int, c_int32, c_size_t, c_uint, c_void_p

from support.raw_fmu import RawFmu, RawInstance

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
LOGGER = CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)
TYPES = (
    "Float32",
    "Float64",
    "Int8",
    "UInt8",
    "Int16",
    "UInt16",
    "Int32",
    "UInt32",
    "Int64",
    "UInt64",
    "Boolean",
    "String",
)


class Fmu(RawFmu):
    """One extracted FMI 3.0 FMU with its library loaded, and helpers to make instances."""

    prefix, platform, token_attribute = "guard3_test_", "x86_64-linux", "instantiationToken"

    @staticmethod
    def type_of(sv):
        return sv.tag

    def __init__(self, path):
        super().__init__(path)
        self.token = self.guid
        self._logger = LOGGER(
            lambda env, status, cat, msg: self.log.append((status, (msg or b"").decode("utf-8", "replace")))
        )
        f = self.lib
        f.fmi3GetVersion.restype = c_char_p
        f.fmi3GetVersion.argtypes = []
        f.fmi3InstantiateCoSimulation.restype = c_void_p
        f.fmi3InstantiateCoSimulation.argtypes = [
            c_char_p,
            c_char_p,
            c_char_p,
            c_bool,
            c_bool,
            c_bool,
            c_bool,
            c_void_p,
            c_size_t,
            c_void_p,
            LOGGER,
            c_void_p,
        ]
        f.fmi3InstantiateModelExchange.restype = c_void_p
        f.fmi3InstantiateModelExchange.argtypes = [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_void_p, LOGGER]
        f.fmi3InstantiateScheduledExecution.restype = c_void_p
        f.fmi3InstantiateScheduledExecution.argtypes = [
            c_char_p,
            c_char_p,
            c_char_p,
            c_bool,
            c_bool,
            c_void_p,
            LOGGER,
            c_void_p,
            c_void_p,
            c_void_p,
        ]
        for name in (
            "fmi3ExitInitializationMode",
            "fmi3EnterEventMode",
            "fmi3Terminate",
            "fmi3Reset",
            "fmi3EnterConfigurationMode",
            "fmi3ExitConfigurationMode",
            "fmi3EnterStepMode",
            "fmi3EvaluateDiscreteStates",
            "fmi3EnterContinuousTimeMode",
        ):
            getattr(f, name).argtypes = [c_void_p]
        f.fmi3FreeInstance.argtypes = [c_void_p]
        f.fmi3FreeInstance.restype = None
        f.fmi3EnterInitializationMode.argtypes = [c_void_p, c_bool, c_double, c_double, c_bool, c_double]
        f.fmi3DoStep.argtypes = [c_void_p, c_double, c_double, c_bool, c_void_p, c_void_p, c_void_p, c_void_p]
        for t in TYPES:
            getattr(f, f"fmi3Get{t}").argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t]
            getattr(f, f"fmi3Set{t}").argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t]
        f.fmi3GetBinary.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p, c_size_t]
        f.fmi3SetBinary.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p, c_size_t]
        f.fmi3GetClock.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p]
        f.fmi3SetClock.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p]
        f.fmi3GetFMUState.argtypes = [c_void_p, POINTER(c_void_p)]
        f.fmi3SetFMUState.argtypes = [c_void_p, c_void_p]
        f.fmi3FreeFMUState.argtypes = [c_void_p, POINTER(c_void_p)]
        f.fmi3SerializedFMUStateSize.argtypes = [c_void_p, c_void_p, POINTER(c_size_t)]
        f.fmi3SerializeFMUState.argtypes = [c_void_p, c_void_p, c_void_p, c_size_t]
        f.fmi3DeserializeFMUState.argtypes = [c_void_p, c_void_p, c_size_t, POINTER(c_void_p)]
        f.fmi3SetDebugLogging.argtypes = [c_void_p, c_bool, c_size_t, c_void_p]
        f.fmi3UpdateDiscreteStates.argtypes = [c_void_p] + [c_void_p] * 6
        f.fmi3GetNumberOfVariableDependencies.argtypes = [c_void_p, c_uint, POINTER(c_size_t)]
        f.fmi3GetNumberOfContinuousStates.argtypes = [c_void_p, POINTER(c_size_t)]
        f.fmi3GetNumberOfEventIndicators.argtypes = [c_void_p, POINTER(c_size_t)]
        f.fmi3SetTime.argtypes = [c_void_p, c_double]
        f.fmi3ActivateModelPartition.argtypes = [c_void_p, c_uint, c_double]
        f.fmi3GetVariableDependencies.argtypes = [c_void_p, c_uint] + [c_void_p] * 4 + [c_size_t]
        f.fmi3GetIntervalDecimal.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]
        f.fmi3GetIntervalFraction.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p, c_void_p]
        f.fmi3GetShiftDecimal.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p]
        f.fmi3GetShiftFraction.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]
        f.fmi3SetIntervalDecimal.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p]
        f.fmi3SetIntervalFraction.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]
        f.fmi3SetShiftDecimal.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p]
        f.fmi3SetShiftFraction.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]
        f.fmi3CompletedIntegratorStep.argtypes = [c_void_p, c_bool, c_void_p, c_void_p]
        for name in (
            "fmi3SetContinuousStates",
            "fmi3GetContinuousStateDerivatives",
            "fmi3GetEventIndicators",
            "fmi3GetContinuousStates",
            "fmi3GetNominalsOfContinuousStates",
        ):
            getattr(f, name).argtypes = [c_void_p, c_void_p, c_size_t]
        f.fmi3GetDirectionalDerivative.argtypes = [
            c_void_p,
            c_void_p,
            c_size_t,
            c_void_p,
            c_size_t,
            c_void_p,
            c_size_t,
            c_void_p,
            c_size_t,
        ]
        f.fmi3GetAdjointDerivative.argtypes = f.fmi3GetDirectionalDerivative.argtypes
        f.fmi3GetOutputDerivatives.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p, c_size_t]

    def resource_path(self):
        """FMI 3.0's resourcePath: a native path with a trailing separator (not a URI)."""
        return str(self.dir / "resources") + "/"

    def instantiate(self, name="i", token=None, event_mode=False, early_return=False, logging=True, resources=None):
        """The raw fmi3InstantiateCoSimulation: the instance pointer or None."""
        return (
            self.lib.fmi3InstantiateCoSimulation(
                name.encode(),
                (self.token if token is None else token).encode(),
                (self.resource_path() if resources is None else resources).encode(),
                False,
                logging,
                event_mode,
                early_return,
                None,
                0,
                None,
                self._logger,
                None,
            )
            or None
        )

    def instance(self, name="i", **kwargs):
        c = self.instantiate(name, **kwargs)
        assert c, self.log
        return Instance(self, c)

    def instantiate_me(self, name="i", token=None, logging=True):
        """The raw fmi3InstantiateModelExchange: the instance pointer or None."""
        return (
            self.lib.fmi3InstantiateModelExchange(
                name.encode(),
                (self.token if token is None else token).encode(),
                self.resource_path().encode(),
                False,
                logging,
                None,
                self._logger,
            )
            or None
        )

    def instance_me(self, name="i", **kwargs):
        c = self.instantiate_me(name, **kwargs)
        assert c, self.log
        return Instance(self, c)


class Instance(RawInstance):
    def _vrs(self, names):
        return (c_uint * len(names))(*[self.vr(n) if isinstance(n, str) else n for n in names])

    def get_float64(self, *names):
        out = (c_double * len(names))()
        return self.f.fmi3GetFloat64(self.c, self._vrs(names), len(names), out, len(names)), list(out)

    def get_int32(self, *names):
        out = (c_int32 * len(names))()
        return self.f.fmi3GetInt32(self.c, self._vrs(names), len(names), out, len(names)), list(out)

    def set_float64(self, **values):
        vals = (c_double * len(values))(*values.values())
        return self.f.fmi3SetFloat64(self.c, self._vrs(list(values)), len(values), vals, len(values))

    def set_int32(self, **values):
        vals = (c_int32 * len(values))(*values.values())
        return self.f.fmi3SetInt32(self.c, self._vrs(list(values)), len(values), vals, len(values))

    def set(self, **values):
        statuses = []
        for name, value in values.items():
            if self.fmu.vars[name][1] == "Int32":
                statuses.append(self.set_int32(**{name: value}))
            else:
                statuses.append(self.set_float64(**{name: value}))
        return max(statuses, default=OK)

    def enter_init(self, tolerance=None, start=0.0, stop=None):
        return self.f.fmi3EnterInitializationMode(
            self.c,
            tolerance is not None,
            0.0 if tolerance is None else tolerance,
            start,
            stop is not None,
            0.0 if stop is None else stop,
        )

    def exit_init(self):
        return self.f.fmi3ExitInitializationMode(self.c)

    def do_step(self, t, h, no_set_prior=True):
        """(status, eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime);
        the out-arguments are primed with values the guard must overwrite."""
        event, terminate, early = c_bool(True), c_bool(True), c_bool(True)
        last = c_double(math.nan)
        s = self.f.fmi3DoStep(self.c, t, h, no_set_prior, byref(event), byref(terminate), byref(early), byref(last))
        return s, event.value, terminate.value, early.value, last.value

    def _me_array(self, fn, n, values=None):
        buf = (c_double * max(n, 1))(*(values or []))
        return getattr(self.f, fn)(self.c, buf, n), list(buf)[:n]

    def states(self, n):
        """fmi3GetContinuousStates: (status, values)."""
        return self._me_array("fmi3GetContinuousStates", n)

    def derivatives(self, n):
        """fmi3GetContinuousStateDerivatives: (status, values)."""
        return self._me_array("fmi3GetContinuousStateDerivatives", n)

    def nominals(self, n):
        return self._me_array("fmi3GetNominalsOfContinuousStates", n)

    def set_states(self, values, n=None):
        return self._me_array("fmi3SetContinuousStates", len(values) if n is None else n, values)[0]

    def set_time(self, t):
        return self.f.fmi3SetTime(self.c, t)

    def event_mode(self):
        return self.f.fmi3EnterEventMode(self.c)

    def continuous_time_mode(self):
        return self.f.fmi3EnterContinuousTimeMode(self.c)

    def completed_step(self):
        """(status, enterEventMode, terminateSimulation), primed with values the guard must overwrite."""
        enter, terminate = c_bool(True), c_bool(True)
        s = self.f.fmi3CompletedIntegratorStep(self.c, True, byref(enter), byref(terminate))
        return s, enter.value, terminate.value

    def update_discrete_states(self):
        """(status, the six out-arguments), primed with values the guard must overwrite."""
        flags = [c_bool(True) for _ in range(5)]
        t = c_double(math.nan)
        s = self.f.fmi3UpdateDiscreteStates(self.c, *(byref(x) for x in flags), byref(t))
        return s, [x.value for x in flags] + [t.value]

    def get_state(self):
        s = c_void_p()
        status = self.f.fmi3GetFMUState(self.c, byref(s))
        return status, s

    def serialize(self, state):
        n = c_size_t()
        assert self.f.fmi3SerializedFMUStateSize(self.c, state, byref(n)) == OK, self.fmu.log[-3:]
        buf = (ctypes.c_char * n.value)()
        assert self.f.fmi3SerializeFMUState(self.c, state, buf, n) == OK, self.fmu.log[-3:]
        return bytes(buf)

    def deserialize(self, data):
        buf = ctypes.create_string_buffer(data, len(data))
        s = c_void_p()
        return self.f.fmi3DeserializeFMUState(self.c, buf, len(data), byref(s)), s

    def free(self):
        self.f.fmi3FreeInstance(self.c)
