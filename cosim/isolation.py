"""Isolated components (issue 30 item 3): an FMU instance in a worker process of its own, so
that an FMU that segfaults, aborts, exits or hangs takes only its process down.

:class:`RemoteInstance` stands in the master for the instance (:class:`cosim.fmi.Instance`'s
methods, and raw get/set/doStep functions with the signatures the exchange and the step loop
call); each call goes to the worker (``python -m cosim.isolation_worker``, started with a
private socket pair: no file name another user could open) and back, pickled: the worker makes
the real instance (:mod:`cosim.isolation_worker`) and answers with the result, the
instance's new log lines and the exception a call raised (a :class:`CosimError` or
:class:`Terminated` as the in-process instance raises it). When the worker dies in a call the
master raises a :class:`CosimError` naming the component, the FMI function, the time and the
signal (or exit status); when it does not answer within the timeout it is killed and the error
says so. The worker dies with the master (PR_SET_PDEATHSIG) and ignores Ctrl-C (the master's).
Each call costs a round trip (tens of microseconds): isolation is for FMUs one does not trust,
not for speed.
"""

import collections
import ctypes
from time import monotonic as _clock

from . import worker_process
from .errors import CosimError, ProcessEnded, Status, Terminated
from .fmi import LOG_LINES
from .fmi2 import Instance2
from .fmi3 import Instance3
from .fmitypes import is_fmi3
from .settings import CALL_TIMEOUT

WORKER_MARK = "COSIM_ISOLATED_WORKER"  # set in a worker's environment
POLL = 0.1  # seconds between looks at a noted interrupt while a call waits
_CTYPES = {name: getattr(ctypes, name) for name in ("c_double", "c_float", "c_int8", "c_uint8", "c_int16")}
_CTYPES.update({n: getattr(ctypes, n) for n in ("c_uint16", "c_int32", "c_uint32", "c_int64", "c_uint64", "c_bool")})
_CTYPES["c_int"] = ctypes.c_int


class RemoteInstance:
    """An instance in a worker process (see the module's docstring); made by
    :func:`cosim.instances.instantiate_fmu` for a component with ``isolation="process"``."""

    def __init__(self, rc, *, logging_on=True, event_mode=True, timeout=CALL_TIMEOUT):
        cls = Instance3 if is_fmi3(rc.model_description) else Instance2
        self.name, self.md, self.version = rc.name, rc.model_description, cls.version
        self.GET_REAL, self.SET_REAL = cls.GET_REAL, cls.SET_REAL
        self._prefix = "fmi3" if cls.version == "3.0" else "fmi2"
        self.log = collections.deque(maxlen=LOG_LINES)
        self.fatal = self.initialized = False
        self.handle = 0
        self.raw_do_step_args = ()
        self.terminate_flag = self.event_flag = self.early_flag = None
        self.timeout = timeout
        self._dead = None
        self._busy = False
        self._proc, self._conn = self._start()
        try:
            instantiate = "fmi3InstantiateCoSimulation" if cls.version == "3.0" else "fmi2Instantiate"
            self.call(instantiate, None, "instantiate", rc, logging_on, event_mode)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _start():
        return worker_process.start("cosim.isolation_worker", WORKER_MARK)

    # -- the round trip -------------------------------------------------------------------
    def _call(self, function, time, method, *args):
        """``method(*args)`` in the worker; its result, or its exception raised here; a dead or
        silent worker is the CosimError of ``function`` at ``time``."""
        if self._dead is not None:
            raise ProcessEnded(self.name, function, Status.FATAL, time, list(self.log), self._dead)
        try:
            self._busy = True  # (until the answer is read: a call cut short leaves one on the way)
            self._conn.send((method, args))
            self._wait(function)
            ok, value, lines = self._conn.recv()
            self._busy = False
        except (EOFError, OSError):
            how = worker_process.ended(self._proc)
            self._gone(f"its process died ({how}; isolation='process': the master goes on)")
        self.log.extend(lines)
        if not ok:
            raise _with_log(value, self.log)
        return value

    def _wait(self, function):
        """Until the worker answers: at most the timeout (then it is killed), and no longer than
        a noted Ctrl-C or SIGTERM (then it is killed and the interrupt raised: an isolated call
        can be cut short, unlike one in this process)."""
        from .interrupts import pending

        end = _clock() + self.timeout
        while not self._conn.poll(min(POLL, max(0.0, end - _clock()))):
            if pending():
                self._proc.kill()
                self._dead = f"its process was killed at an interrupt during {function}"
                self.fatal = True
                raise KeyboardInterrupt(f"interrupted during {function} of {self.name} (its process killed)")
            if _clock() >= end:
                self._proc.kill()
                self._gone(f"no answer within {self.timeout!r} s (isolation='process'): its process was killed")

    def _gone(self, why):
        self._dead = why
        self.fatal = True
        raise _Gone(why)

    def call(self, function, time, method, *args):
        try:
            return self._call(function, time, method, *args)
        except _Gone as gone:
            raise ProcessEnded(self.name, function, Status.FATAL, time, list(self.log), str(gone)) from None

    # -- what the step loop and the exchange call -----------------------------------------
    def raw_do_step(self, handle, t, h, flag, *args):
        return self.call(f"{self._prefix}DoStep", t, "do_step", t, h)

    do_step = raw_do_step

    def step_failed(self, status, time, step):
        self.call(f"{self._prefix}DoStep", time, "step_failed", status, time, step)

    def get_real(self, handle, vrs, n, address, *extra):
        status, values = self.call(self.GET_REAL, None, "get_real", list(vrs[:n]))
        if status <= Status.WARNING:
            (ctypes.c_double * n).from_address(address)[:] = values
        return status

    def set_real(self, handle, vrs, n, address, *extra):
        values = list((ctypes.c_double * n).from_address(address))
        return self.call(self.SET_REAL, None, "set_real", list(vrs[:n]), values)

    def value_args(self, n):
        return ()

    def typed_raw(self, typ, direction):
        ctype_name, function = self.call(f"{self._prefix}{direction.capitalize()}{typ}", None, "typed", typ, direction)

        def get(handle, vrs, n, buf):
            status, values = self.call(function, None, "typed_get", typ, list(vrs[:n]))
            for k, v in enumerate(values):
                buf[k] = v
            return status

        def set_(handle, vrs, n, buf):
            return self.call(function, None, "typed_set", typ, list(vrs[:n]), list(buf[:n]))

        return (get if direction == "get" else set_), _CTYPES[ctype_name], function

    def fail(self, function, status, time, detail=""):
        if status == Status.FATAL:
            self.fatal = True
        raise CosimError(self.name, function, status, time, list(self.log), detail)

    def __getattr__(self, method):
        """The rest of :class:`cosim.fmi.Instance`'s methods, forwarded (their own errors)."""
        if method.startswith("_") or method not in FORWARDED:
            raise AttributeError(method)

        def forward(*args):
            time = args[-1] if args and method in TIMED else None
            return self.call(method, time, method, *args)

        return forward

    @property
    def events(self):
        return self.call("events", None, "events") if self._dead is None else 0

    def close(self):
        """Close the instance in the worker and end it (the worker's errors returned); a dead
        worker is only waited for."""
        errors = []
        if self._busy and self._dead is None:  # a call was cut short (an exception in it): end the worker
            self._proc.kill()
            self._dead = "its process was killed: a call to it was cut short"
        if self._dead is None:
            try:
                errors = self._call("close", None, "close")
            except (CosimError, _Gone) as exc:
                errors = [exc]
        worker_process.reap(self._proc, self._conn)
        return errors


def _with_log(exc, log):
    """A CosimError or Terminated from the worker made again with the master's log of the
    instance (the worker's holds only the lines since its last answer)."""
    if not isinstance(exc, (CosimError, Terminated)):
        return exc
    cls, args = exc.__reduce__()
    args = list(args)
    args[4 if isinstance(exc, CosimError) else 3] = list(log)
    return cls(*args)


class _Gone(Exception):
    """The worker died or went silent (raised inside :meth:`RemoteInstance._call`)."""


# the instance's methods forwarded as they are (and those whose last argument is the time)
FORWARDED = {
    "setup_experiment",
    "enter_initialization_mode",
    "exit_initialization_mode",
    "set_value",
    "get_value",
    "get_values",
    "get_state",
    "set_state",
    "free_state",
    "handle_event",
}
TIMED = {"enter_initialization_mode", "exit_initialization_mode", "get_state", "set_state", "free_state"}
