"""The worker process of an isolated component (:mod:`cosim.isolation`): ``python -m
cosim.isolation_worker FD MASTER_PID`` makes the real instance in this process and answers the
master's calls on the socket ``FD`` until "close" or the socket's end
(:func:`cosim.worker_process.serve`: it dies with the master and ignores Ctrl-C, the master's)."""

import ctypes
import sys

from .isolation import FORWARDED


class _Worker:
    """The real instance and the calls the master sends (each ``method(*args)`` of this class)."""

    def __init__(self):
        self.inst = None
        self.states = {}

    def instantiate(self, rc, logging_on, event_mode):
        from dataclasses import replace

        from .instances import instantiate_fmu

        # here, in this process (the component's isolation is what brought it here)
        self.inst = instantiate_fmu(replace(rc, isolation=None), logging_on=logging_on, event_mode=event_mode)

    def do_step(self, t, h):
        inst = self.inst
        return inst.do_step(inst.handle, t, h, 1)

    def step_failed(self, status, time, step):
        self.inst.step_failed(status, time, step)

    def get_real(self, vrs):
        inst, n = self.inst, len(vrs)
        out = (ctypes.c_double * n)()
        status = inst.get_real(inst.handle, (ctypes.c_uint * n)(*vrs), n, ctypes.addressof(out), *inst.value_args(n))
        return status, list(out)

    def set_real(self, vrs, values):
        inst, n = self.inst, len(vrs)
        buf = (ctypes.c_double * n)(*values)
        return inst.set_real(inst.handle, (ctypes.c_uint * n)(*vrs), n, ctypes.addressof(buf), *inst.value_args(n))

    def typed(self, typ, direction):
        _, ctype, function = self.inst.typed_raw(typ, direction)
        return ctype.__name__, function

    def typed_get(self, typ, vrs):
        fn, ctype, _ = self.inst.typed_raw(typ, "get")
        n = len(vrs)
        buf = (ctype * n)()
        status = fn(self.inst.handle, (ctypes.c_uint * n)(*vrs), n, buf)
        return status, list(buf)

    def typed_set(self, typ, vrs, values):
        fn, ctype, _ = self.inst.typed_raw(typ, "set")
        n = len(vrs)
        return fn(self.inst.handle, (ctypes.c_uint * n)(*vrs), n, (ctype * n)(*values))

    def get_state(self, time):
        key = len(self.states) + 1
        while key in self.states:
            key += 1
        self.states[key] = self.inst.get_state(time)
        return key

    def set_state(self, key, time):
        self.inst.set_state(self.states[key], time)

    def free_state(self, key, time):
        self.inst.free_state(self.states.pop(key), time)

    def events(self):
        return getattr(self.inst, "events", 0)

    def close(self):
        return [str(e) for e in self.inst.close()] if self.inst is not None else []

    def __getattr__(self, method):
        if method in FORWARDED:
            return getattr(self.inst, method)
        raise AttributeError(method)

    def new_lines(self):
        """The instance's log lines since the last answer (moved to the master's log, which
        keeps the last 200 as an in-process instance's does)."""
        log = getattr(self.inst, "log", None)
        if not log:
            return []
        lines = list(log)
        log.clear()
        return lines


if __name__ == "__main__":
    from .worker_process import serve

    serve(int(sys.argv[1]), int(sys.argv[2]), _Worker())
