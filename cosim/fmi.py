"""One FMU instance for the master: fmpy's FMU2Slave plus fast raw calls and a log.

The hot path uses the shared library's functions directly (own ctypes function objects
with fixed argument types, preallocated arrays), the rest goes through fmpy.
"""
import collections
import ctypes
import os
import shutil
import sys
from pathlib import Path
from ctypes import byref, c_double, c_int, c_size_t, c_uint, c_void_p

import tempfile

import fmpy
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, calloc, free)

from .errors import CosimError, Terminated
from .files import Archive, fmu_entries

try:                                    # formats the printf-style messages of the FMU
    from fmpy.logging import addLoggerProxy
except ImportError:                     # pragma: no cover - older fmpy
    addLoggerProxy = None

LOG_LINES = 200

# fmpy's native logger proxy (which formats printf-style messages) keeps one global
# target, so every instance registers the same dispatcher and is told apart by its
# componentEnvironment.
_LOGS = {}
_NEXT_ID = [1]


def _dispatch(env, instance_name, status, category, message):
    log = _LOGS.get(env or 0)
    if log is None:
        return
    text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
    cat = category.decode("utf-8", "replace") if isinstance(category, bytes) else str(category)
    log.append(f"[{cat}] {text}")


_DISPATCH = fmi2CallbackLoggerTYPE(_dispatch)
_LIBRARY_USERS = collections.Counter()       # loaded shared library path -> live instances


def extract_fmu(path, limits=None):
    """Extract what running the FMU here needs (modelDescription.xml, resources/, the binary of
    this platform) into a new temporary folder; documentation, sources and other platforms'
    binaries stay in the archive. Links are not extracted; the archive is read within
    ``limits`` (a :class:`cosim.files.ArchiveLimits`, default its defaults). Returns the folder;
    an archive over a limit or malformed is a :class:`cosim.errors.ArchiveError`, any other
    failure a :class:`CosimError` naming the FMU (function "extract"); neither leaves a folder
    behind."""
    folder = tempfile.mkdtemp(prefix="cosim_fmu_")
    try:
        with Archive(path, limits) as archive:
            wanted = fmu_entries(archive)
            for info in wanted:
                if (info.external_attr >> 16) & 0o170000 == 0o120000:
                    raise archive.error(info.filename, "is a symbolic link", None)
            archive.declared(wanted)
            for info in wanted:
                archive.extract(info, folder)
    except BaseException as exc:
        shutil.rmtree(folder, ignore_errors=True)
        if isinstance(exc, (OSError, RuntimeError)):
            raise CosimError(Path(path).stem, "extract", 3, None, [],
                             f"cannot extract {Path(path).name}: {exc}") from None
        raise
    return folder


class Extractions:
    """One extraction (hence one loaded shared library) per FMU file, shared by all the
    instances of that file in one run; released when its last instance is closed: the
    folder is removed and the ``sys.path`` entries an FMU written in Python (pythonfmu) added
    for it are taken out again."""

    def __init__(self, limits=None):
        self._dirs = {}                   # resolved path -> [folder, users]
        self.limits = limits              # cosim.files.ArchiveLimits of every extraction

    def acquire(self, path):
        key = str(Path(path).resolve())
        entry = self._dirs.get(key)
        if entry is None:
            entry = self._dirs[key] = [extract_fmu(path, self.limits), 0]
        entry[1] += 1
        return entry[0]

    def release(self, path):
        key = str(Path(path).resolve())
        entry = self._dirs.get(key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] <= 0:
            del self._dirs[key]
            remove_folder(entry[0])

    def close(self):
        for folder, _ in self._dirs.values():
            remove_folder(folder)
        self._dirs.clear()


def remove_folder(folder):
    """Remove an extraction folder and every ``sys.path`` entry inside it."""
    prefix = os.path.join(os.path.realpath(folder), "")
    sys.path[:] = [p for p in sys.path if not os.path.join(os.path.realpath(p), "").startswith(prefix)]
    shutil.rmtree(folder, ignore_errors=True)


def _raw(dll, name, argtypes):
    """A new function object for the hot path (not fmpy's checked wrapper), called the
    ``ctypes.PyDLL`` way: the GIL stays held during the call. An FMU written in Python
    (pythonfmu) takes the GIL again at once inside every call, so releasing it first only
    costs time (about 0.3 us a call, measured); the master is single-threaded."""
    fn = ctypes.PyDLL(dll._name, handle=dll._handle)[name]
    fn.argtypes = argtypes
    fn.restype = c_int
    return fn


class Instance:
    """An instantiated FMI 2.0 co-simulation FMU (one component of the system).

    ``Instance(rc)`` of an FMI 3.0 component gives a :class:`cosim.fmi3.Instance3`, which has
    the same methods: what differs between the versions stays behind them (the master calls
    :meth:`setup_experiment`, :meth:`enter_initialization_mode`, :meth:`do_step` ...)."""

    fmi3 = False                        # the raw get/set functions take no nValues argument
    version = "2.0"

    def __new__(cls, resolved_component, **kwargs):
        if cls is Instance and str(resolved_component.model_description.fmiVersion).startswith("3."):
            from .fmi3 import Instance3
            cls = Instance3
        return super().__new__(cls)

    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        rc = resolved_component
        self.name = rc.name
        self.md = rc.model_description
        self.log = collections.deque(maxlen=LOG_LINES)
        self.initialized = False
        self.fmu = None
        self._env = None
        self._fmu_path = rc.fmu
        self._extractions = extractions
        self.unzip_dir = extractions.acquire(rc.fmu) if extractions is not None else extract_fmu(rc.fmu)
        try:
            cwd = os.getcwd()
            try:
                self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                                     modelIdentifier=self.md.coSimulation.modelIdentifier,
                                     instanceName=rc.name)
            except Exception as exc:     # fmpy raises plain exceptions when the library fails
                os.chdir(cwd)            # fmpy leaves the working folder in the binary's folder then
                raise CosimError(rc.name, "load", 3, None, [],
                                 f"cannot load the binary of {rc.fmu.name} for platform {fmpy.platform}: "
                                 f"{str(exc).strip() or type(exc).__name__}") from None
            self._env = _NEXT_ID[0]
            _NEXT_ID[0] += 1
            _LOGS[self._env] = self.log
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = _DISPATCH
            self._callbacks.componentEnvironment = self._env
            self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            if addLoggerProxy is not None:
                addLoggerProxy(byref(self._callbacks))
            self.call("fmi2Instantiate", None, self.fmu.instantiate, callbacks=self._callbacks,
                      loggingOn=logging_on)
        except BaseException:
            self.close()
            raise
        dll = self.fmu.dll
        self._library = dll._name
        _LIBRARY_USERS[self._library] += 1
        self.fatal = False
        self.handle = c_void_p(self.fmu.component)
        self._raw_fns = {}
        self.get_real = _raw(dll, "fmi2GetReal", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.set_real = _raw(dll, "fmi2SetReal", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.do_step = _raw(dll, "fmi2DoStep", [c_void_p, c_double, c_double, c_int])

    # -- the life cycle, as the master drives it -------------------------------------------
    def setup_experiment(self, t0, t1, tolerance=None):
        self.call("fmi2SetupExperiment", t0, self.fmu.setupExperiment, tolerance=tolerance,
                  startTime=t0, stopTime=t1)

    def enter_initialization_mode(self, t0):
        self.call("fmi2EnterInitializationMode", t0, self.fmu.enterInitializationMode)
        self.initialized = True

    def exit_initialization_mode(self, t0):
        self.call("fmi2ExitInitializationMode", t0, self.fmu.exitInitializationMode)

    def typed_raw(self, typ, direction):
        """``(fn, ctype, function name)`` for reading ("get") or writing ("set") values of the
        non-Real row type ``typ``; ``fn(handle, vrs, n, buffer)`` returns the status."""
        name = f"fmi2{direction.capitalize()}{'Boolean' if typ == 'Boolean' else 'Integer'}"
        return self.raw(name), c_int, name

    def fail(self, function, status, time, detail=""):
        """Raise the :class:`CosimError` of a failed call. After fmi2Fatal no further FMI call
        is made on this instance (pythonfmu's binary keeps dangling pointers then)."""
        if status == 4:
            self.fatal = True
        raise CosimError(self.name, function, status, time, list(self.log), detail)

    def step_failed(self, status, time, step):
        """A doStep that did not return OK: fmi2Discard with fmi2Terminated raises
        :class:`Terminated` (the FMU ended the simulation), anything else a CosimError."""
        if status == 2:
            flag = c_int(0)
            try:
                asked = self.raw_status("fmi2GetBooleanStatus")(self.handle, 3, byref(flag))   # fmi2Terminated
            except AttributeError:
                asked = 3
            if asked == 0 and flag.value:
                last = c_double(time)
                if self.raw_status("fmi2GetRealStatus")(self.handle, 2, byref(last)) != 0:  # LastSuccessfulTime
                    last = c_double(time)
                raise Terminated(self.name, time, last.value, list(self.log), step_size=step)
        self.fail("fmi2DoStep", status, time, f"step size {step!r}")

    def raw_status(self, name):
        fn = self._raw_fns.get(name)
        if fn is None:
            fn = self._raw_fns[name] = _raw(self.fmu.dll, name, [c_void_p, c_int, c_void_p])
        return fn

    def call(self, function, time, fn, *args, **kwargs):
        """Call an fmpy method, turning its exception into a :class:`CosimError`."""
        try:
            return fn(*args, **kwargs)
        except CosimError:
            raise
        except Exception as exc:
            status = getattr(exc, "status", 3)
            self.fail(function, status, time, "" if hasattr(exc, "status") else str(exc))

    # -- typed access used outside the hot loop ----------------------------------------
    def set_value(self, var, value, time=None):
        vr = [var.valueReference]
        f = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
             "Enumeration": self.fmu.setInteger, "Boolean": self.fmu.setBoolean,
             "String": self.fmu.setString}[var.type]
        if var.type == "String":            # fmpy's setString encodes to UTF-8 itself
            value = value.decode("utf-8") if isinstance(value, bytes) else str(value)
        self.call(f"fmi2Set{var.type if var.type != 'Enumeration' else 'Integer'}", time, f, vr, [value])

    def get_value(self, var, time=None):
        vr = [var.valueReference]
        f = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
             "Enumeration": self.fmu.getInteger, "Boolean": self.fmu.getBoolean,
             "String": self.fmu.getString}[var.type]
        value = self.call(f"fmi2Get{var.type if var.type != 'Enumeration' else 'Integer'}", time, f, vr)[0]
        if var.type == "String":
            return "" if value is None else value.decode("utf-8", "replace")
        return value

    def raw(self, name):
        """A raw ctypes function of the FMU's library (called like the hot-path ones)."""
        fn = self._raw_fns.get(name)
        if fn is None:
            fn = self._raw_fns[name] = _raw(self.fmu.dll, name, [c_void_p, c_void_p, c_size_t, c_void_p])
        return fn

    def _free_instance(self):
        self.fmu.fmi2FreeInstance(self.fmu.component)

    def get_state(self, time):
        return self.call("fmi2GetFMUstate", time, self.fmu.getFMUstate)

    def set_state(self, state, time):
        self.call("fmi2SetFMUstate", time, self.fmu.setFMUstate, state)

    def free_state(self, state, time):
        self.call("fmi2FreeFMUstate", time, self.fmu.freeFMUstate, state)

    def close(self):
        """Terminate (if initialized), free the instance, unload its library and remove the
        unzip folder. After the last instance of a library is freed and before it is
        unloaded, its ``finalizePythonInterpreter()`` is called when it exports one (FMUs made
        with pythonfmu 0.7.0 otherwise write into freed memory at process exit). After
        fmi2Fatal the instance is left alone: no terminate, no free, no unload."""
        errors = []
        if self.fmu is not None and getattr(self.fmu, "component", None) is not None:
            if getattr(self, "fatal", False):
                self.fmu.component = None
                _LIBRARY_USERS[self._library] -= 1
            else:
                if self.initialized:
                    try:
                        self.fmu.terminate()
                    except Exception as exc:   # an instance in the error state cannot terminate
                        errors.append(exc)
                try:
                    self._free_instance()
                except Exception as exc:
                    errors.append(exc)
                self.fmu.component = None
                _LIBRARY_USERS[self._library] -= 1
                if _LIBRARY_USERS[self._library] <= 0:
                    del _LIBRARY_USERS[self._library]
                    finalize = getattr(self.fmu.dll, "finalizePythonInterpreter", None)
                    if finalize is not None:
                        finalize.restype = None
                        finalize.argtypes = []
                        finalize()
                try:
                    self.fmu.freeLibrary()
                except Exception as exc:
                    errors.append(exc)
        _LOGS.pop(getattr(self, "_env", None), None)
        if self.unzip_dir is not None:
            if self._extractions is not None:
                self._extractions.release(self._fmu_path)
            else:
                remove_folder(self.unzip_dir)
            self.unzip_dir = None
        return errors


def real_array(values):
    return (c_double * len(values))(*values)


def vr_array(vrs):
    return (c_uint * len(vrs))(*vrs)


__all__ = ["Extractions", "Instance", "extract_fmu", "real_array", "vr_array"]
