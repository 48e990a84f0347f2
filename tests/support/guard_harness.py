"""A raw FMI 2.0 host over ctypes for the guard tests: every function with explicit
arguments, the log captured, nothing of fmpy's checking in between."""

import ctypes
from ctypes import CFUNCTYPE, POINTER, Structure, byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p

from support.raw_fmu import RawFmu, RawInstance

LOGGER = CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)
ALLOC = CFUNCTYPE(c_void_p, c_size_t, c_size_t)
FREE = CFUNCTYPE(None, c_void_p)
STEP_FINISHED = CFUNCTYPE(None, c_void_p, c_int)
_libc = ctypes.CDLL(None)
_libc.calloc.restype = c_void_p
_libc.calloc.argtypes = [c_size_t, c_size_t]
_libc.free.argtypes = [c_void_p]


class Callbacks(Structure):
    _fields_ = [
        ("logger", LOGGER),
        ("allocateMemory", ALLOC),
        ("freeMemory", FREE),
        ("stepFinished", c_void_p),
        ("componentEnvironment", c_void_p),
    ]


class Fmu(RawFmu):
    """One extracted FMU with its library loaded, and helpers to make instances."""

    prefix = "guard_test_"

    def __init__(self, path):
        super().__init__(path)
        self._logger = LOGGER(
            lambda env, name, status, cat, msg: self.log.append((status, (msg or b"").decode("utf-8", "replace")))
        )
        self.callbacks = Callbacks(self._logger, ALLOC(_libc.calloc), FREE(_libc.free), None, None)
        f = self.lib
        f.fmi2Instantiate.restype = c_void_p
        f.fmi2Instantiate.argtypes = [c_char_p, c_int, c_char_p, c_char_p, POINTER(Callbacks), c_int, c_int]
        for name in (
            "fmi2EnterInitializationMode",
            "fmi2ExitInitializationMode",
            "fmi2Terminate",
            "fmi2Reset",
            "fmi2CancelStep",
        ):
            getattr(f, name).argtypes = [c_void_p]
        f.fmi2FreeInstance.argtypes = [c_void_p]
        f.fmi2FreeInstance.restype = None
        f.fmi2SetupExperiment.argtypes = [c_void_p, c_int, c_double, c_double, c_int, c_double]
        f.fmi2DoStep.argtypes = [c_void_p, c_double, c_double, c_int]
        for t in ("Real", "Integer", "Boolean", "String"):
            getattr(f, f"fmi2Get{t}").argtypes = [c_void_p, c_void_p, c_size_t, c_void_p]
            getattr(f, f"fmi2Set{t}").argtypes = [c_void_p, c_void_p, c_size_t, c_void_p]
        f.fmi2GetFMUstate.argtypes = [c_void_p, POINTER(c_void_p)]
        f.fmi2SetFMUstate.argtypes = [c_void_p, c_void_p]
        f.fmi2FreeFMUstate.argtypes = [c_void_p, POINTER(c_void_p)]
        f.fmi2SerializedFMUstateSize.argtypes = [c_void_p, c_void_p, POINTER(c_size_t)]
        f.fmi2SerializeFMUstate.argtypes = [c_void_p, c_void_p, c_void_p, c_size_t]
        f.fmi2DeSerializeFMUstate.argtypes = [c_void_p, c_void_p, c_size_t, POINTER(c_void_p)]
        f.fmi2SetDebugLogging.argtypes = [c_void_p, c_int, c_size_t, c_void_p]
        for t, ct in (("", c_int), ("Real", c_double), ("Integer", c_int), ("Boolean", c_int), ("String", c_char_p)):
            getattr(f, f"fmi2Get{t}Status").argtypes = [c_void_p, c_int, POINTER(ct)]
        f.fmi2SetRealInputDerivatives.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]
        f.fmi2GetRealOutputDerivatives.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]
        f.fmi2GetDirectionalDerivative.argtypes = [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t, c_void_p, c_void_p]

    def instance(self, name="i"):
        c = self.lib.fmi2Instantiate(
            name.encode(),
            1,
            self.guid.encode(),
            (self.dir / "resources").as_uri().encode(),
            byref(self.callbacks),
            0,
            1,
        )
        assert c, self.log
        return Instance(self, c)


class Instance(RawInstance):
    def get_real(self, *names):
        vrs = (c_uint * len(names))(*[self.vr(n) for n in names])
        out = (c_double * len(names))()
        return self.f.fmi2GetReal(self.c, vrs, len(names), out), list(out)

    def set_real(self, **values):
        vrs = (c_uint * len(values))(*[self.vr(n) for n in values])
        vals = (c_double * len(values))(*values.values())
        return self.f.fmi2SetReal(self.c, vrs, len(values), vals)

    def set_integer(self, **values):
        vrs = (c_uint * len(values))(*[self.vr(n) for n in values])
        vals = (c_int * len(values))(*values.values())
        return self.f.fmi2SetInteger(self.c, vrs, len(values), vals)

    def set(self, **values):
        statuses = []
        for name, value in values.items():
            if self.fmu.vars[name][1] == "Integer":
                statuses.append(self.set_integer(**{name: value}))
            else:
                statuses.append(self.set_real(**{name: value}))
        return max(statuses, default=0)

    def setup(self):
        return self.f.fmi2SetupExperiment(self.c, 0, 0.0, 0.0, 0, 0.0)

    def get_state(self):
        s = c_void_p()
        status = self.f.fmi2GetFMUstate(self.c, byref(s))
        return status, s

    def serialize(self, state):
        n = c_size_t()
        assert self.f.fmi2SerializedFMUstateSize(self.c, state, byref(n)) == 0, self.fmu.log[-3:]
        buf = (ctypes.c_char * n.value)()
        assert self.f.fmi2SerializeFMUstate(self.c, state, buf, n) == 0, self.fmu.log[-3:]
        return bytes(buf)

    def deserialize(self, data):
        buf = ctypes.create_string_buffer(data, len(data))
        s = c_void_p()
        return self.f.fmi2DeSerializeFMUstate(self.c, buf, len(data), byref(s)), s

    def free(self):
        self.f.fmi2FreeInstance(self.c)
