"""What an FMU instance is for the master, whatever its FMI version: the extraction of the
archive, the log, the calls through fmpy turned into :class:`CosimError`, the closing (terminate,
free, unload, remove), in :class:`Instance`. The FMI 2.0 and 3.0 instances are built on it
(:class:`cosim.fmi2.Instance2`, :class:`cosim.fmi3.Instance3`) and made by
:func:`cosim.instances.instantiate_fmu`.

The hot path uses the shared library's functions directly (own ctypes function objects
with fixed argument types, preallocated arrays), the rest goes through fmpy.
"""

import collections
import ctypes
import os
import sys
from pathlib import Path
from ctypes import c_double, c_int, c_uint, c_void_p

import fmpy

from .errors import CosimError, Status
from .files import Archive, fmu_entries, remove_temporary_folder, temporary_folder

LOG_LINES = 200

# a log callback that cannot carry a closure (FMI 2.0 through fmpy's native logger proxy, which
# formats printf-style messages and keeps one global target) finds the instance's log by the
# environment number the instance registered (:meth:`Instance.log_environment`)
_LOGS: dict[int, object] = {}  # environment number -> the instance's log
_NEXT_ID = [1]
_LIBRARY_USERS: collections.Counter[str] = collections.Counter()  # loaded shared library path -> live instances


MAX_EVENT_ITERATIONS = 1000  # rounds of discrete-state updates at one event before it is an error


def log_line(category, message):
    """One line of an instance's log: ``[category] message`` (bytes decoded as UTF-8)."""
    text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
    cat = category.decode("utf-8", "replace") if isinstance(category, bytes) else str(category)
    return f"[{cat}] {text}"


def dispatch_log(env, instance_name, status, category, message):
    """A log callback for every instance: the message goes to the log registered as ``env``."""
    log = _LOGS.get(env or 0)
    if log is not None:
        log.append(log_line(category, message))


def extract_fmu(path, limits=None):
    """Extract what running the FMU here needs (modelDescription.xml, resources/, the binary of
    this platform) into a new temporary folder; documentation, sources and other platforms'
    binaries stay in the archive. Links are not extracted; the archive is read within
    ``limits`` (a :class:`cosim.files.ArchiveLimits`, default its defaults). Returns the folder;
    an archive over a limit or malformed is a :class:`cosim.errors.ArchiveError`, any other
    failure a :class:`CosimError` naming the FMU (function "extract"); neither leaves a folder
    behind."""
    folder = temporary_folder("cosim_fmu_")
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
        remove_temporary_folder(folder)
        if isinstance(exc, (OSError, RuntimeError)):
            raise CosimError(
                Path(path).stem, "extract", Status.ERROR, None, [], f"cannot extract {Path(path).name}: {exc}"
            ) from None
        raise
    return folder


class Extractions:
    """One extraction (hence one loaded shared library) per FMU file, shared by all the
    instances of that file in one run; released when its last instance is closed: the
    folder is removed and the ``sys.path`` entries an FMU written in Python (pythonfmu) added
    for it are taken out again."""

    def __init__(self, limits=None):
        self._dirs = {}  # resolved path -> [folder, users]
        self.limits = limits  # cosim.files.ArchiveLimits of every extraction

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
    remove_temporary_folder(folder)


def raw_call(dll, name, argtypes, hold_gil=True):
    """A new function object for the hot path (not fmpy's checked wrapper), called the
    ``ctypes.PyDLL`` way: the GIL stays held during the call. An FMU written in Python
    (pythonfmu) takes the GIL again at once inside every call, so releasing it first only
    costs time (about 0.3 us a call, measured); the master is single-threaded. ``hold_gil``
    False (the doStep of an FMU not written in Python, see :func:`in_python`): the GIL is
    released (``ctypes.CDLL``) during a call that may take minutes, so that a command can see a
    Ctrl-C meanwhile (:func:`cosim.console.deferring`)."""
    fn = (ctypes.PyDLL if hold_gil else ctypes.CDLL)(dll._name, handle=dll._handle)[name]
    fn.argtypes = argtypes
    fn.restype = c_int
    return fn


def in_python(md):
    """Whether the FMU of model description ``md`` runs Python (pythonfmu, pythonfmu3)."""
    return (md.generationTool or "").lower().startswith("pythonfmu")


class Instance:
    """An instantiated co-simulation FMU (one component of the system), of any FMI version.

    A version's class (:class:`cosim.fmi2.Instance2`, :class:`cosim.fmi3.Instance3`) names its
    fmpy slave class (``slave_class``), instantiates it (``_instantiate``) and binds the raw
    functions of the hot path after ``super().__init__``; what differs between the versions
    stays behind the same methods (the master calls :meth:`setup_experiment`,
    :meth:`enter_initialization_mode`, :meth:`do_step` ...) and these attributes, which the
    generated step loop of :mod:`cosim.exchange` inlines:

    ``get_real``, ``set_real``
        raw ``fn(handle, vrs, n, values, *value_args(n))`` of the Real (FMI 3.0: Float64)
        values, named ``GET_REAL``, ``SET_REAL``;
    ``raw_do_step``, ``raw_do_step_args``, ``terminate_flag``
        ``raw_do_step(handle, t, h, noSetFMUStatePriorToCurrentPoint, *raw_do_step_args)``
        returns the status; ``terminate_flag`` (a ctypes bool, or None when the status says it
        all) is true when the FMU asked to end the simulation: then, as on any status above
        WARNING, :meth:`step_failed` says what happened;
    ``do_step``
        ``do_step(handle, t, h, noSetFMUStatePriorToCurrentPoint) -> status``, a requested end
        reported as DISCARD.
    """

    version: str | None = None
    slave_class: type | None = None  # fmpy's FMU2Slave or FMU3Slave (FMU2Model, FMU3Model: ME)
    interface = "coSimulation"  # the model description's interface element ("modelExchange": ME)
    GET_REAL: str | None = None  # the names of the raw Real functions, for errors
    SET_REAL: str | None = None

    def __init__(self, resolved_component, *, logging_on=True, extractions=None):
        if self.slave_class is None:
            raise TypeError(
                "cosim.fmi.Instance is the base of the FMI versions' instances: "
                "make one with cosim.instances.instantiate_fmu"
            )
        rc = resolved_component
        self.name = rc.name
        self.md = rc.model_description
        self.log = collections.deque(maxlen=LOG_LINES)
        self.initialized = False
        self.fatal = False
        self.fmu = None
        self._env = None
        self._library = None
        self._fmu_path = rc.fmu
        self._extractions = extractions
        self.unzip_dir = extractions.acquire(rc.fmu) if extractions is not None else extract_fmu(rc.fmu)
        try:
            cwd = os.getcwd()
            try:
                self.fmu = self.slave_class(
                    guid=self.md.guid,
                    unzipDirectory=self.unzip_dir,
                    modelIdentifier=getattr(self.md, self.interface).modelIdentifier,
                    instanceName=rc.name,
                )
            except Exception as exc:  # fmpy raises plain exceptions when the library fails
                os.chdir(cwd)  # fmpy leaves the working folder in the binary's folder then
                raise CosimError(
                    rc.name,
                    "load",
                    Status.ERROR,
                    None,
                    [],
                    f"cannot load the binary of {rc.fmu.name} for platform {fmpy.platform}: "
                    f"{str(exc).strip() or type(exc).__name__}",
                ) from None
            self._instantiate(logging_on)
        except BaseException:
            self.close()
            raise
        self._library = self.fmu.dll._name
        _LIBRARY_USERS[self._library] += 1
        self.handle = c_void_p(self.fmu.component)
        self._raw_fns = {}

    def _instantiate(self, logging_on):
        """fmi2Instantiate / fmi3InstantiateCoSimulation through ``self.fmu`` (a version's)."""
        raise NotImplementedError

    def log_environment(self):
        """A new number under which a log callback without closure (:func:`dispatch_log`)
        finds this instance's log; forgotten when the instance is closed."""
        self._env = _NEXT_ID[0]
        _NEXT_ID[0] += 1
        _LOGS[self._env] = self.log
        return self._env

    def value_args(self, n):
        """The arguments the raw get/set functions take after the values (FMI 3.0: nValues)."""
        return ()

    def fail(self, function, status, time, detail=""):
        """Raise the :class:`CosimError` of a failed call. After FATAL no further FMI call
        is made on this instance (pythonfmu's binary keeps dangling pointers then)."""
        if status == Status.FATAL:
            self.fatal = True
        raise CosimError(self.name, function, status, time, list(self.log), detail)

    def call(self, function, time, fn, *args, **kwargs):
        """Call an fmpy method, turning its exception into a :class:`CosimError`."""
        try:
            return fn(*args, **kwargs)
        except CosimError:
            raise
        except Exception as exc:
            status = getattr(exc, "status", Status.ERROR)
            self.fail(function, status, time, "" if hasattr(exc, "status") else str(exc))

    def raw_function(self, name, argtypes, hold_gil=True):
        """A raw ctypes function of this instance's library (see :func:`raw_call`)."""
        return raw_call(self.fmu.dll, name, argtypes, hold_gil)

    def _free_instance(self):
        raise NotImplementedError

    def close(self):
        """Terminate (if initialized), free the instance, unload its library and remove the
        unzip folder. After the last instance of a library is freed and before it is
        unloaded, its ``finalizePythonInterpreter()`` is called when it exports one (FMUs made
        with pythonfmu 0.7.0 otherwise write into freed memory at process exit). After
        a FATAL status the instance is left alone: no terminate, no free, no unload."""
        errors = []
        if self.fmu is not None and getattr(self.fmu, "component", None) is not None:
            if self.fatal:
                self.fmu.component = None
                if self._library is not None:
                    _LIBRARY_USERS[self._library] -= 1
            else:
                if self.initialized:
                    try:
                        self.fmu.terminate()
                    except Exception as exc:  # an instance in the error state cannot terminate
                        errors.append(exc)
                try:
                    self._free_instance()
                except Exception as exc:
                    errors.append(exc)
                self.fmu.component = None
                if self._library is not None:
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
        _LOGS.pop(self._env, None)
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


__all__ = ["Extractions", "Instance", "dispatch_log", "extract_fmu", "log_line", "raw_call", "real_array", "vr_array"]
