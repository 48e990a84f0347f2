"""Ctrl-C (and SIGTERM, SIGHUP) while FMUs run Python in this process: noted, and acted on at
the next communication point (:class:`DeferredInterrupt`, :func:`check_interrupt`), by
:class:`cosim.Simulation` and the runs without FMUs alike."""

import signal
import threading

from . import console

_ACTIVE: list = []  # the flags of the DeferredInterrupt blocks in force (innermost last)


def pending():
    """A signal noted by the innermost :class:`DeferredInterrupt` and not yet acted on: a call
    that can be cut short (an isolated FMU's, :mod:`cosim.isolation`) stops waiting then."""
    return bool(_ACTIVE and _ACTIVE[-1][0])


_THREADS: dict = {}  # id() of a flag in _ACTIVE -> the ident of the thread whose block it is


def interrupt_thread(ident):
    """The DeferredInterrupt blocks in force in thread ``ident`` noted as interrupted (SIGINT):
    its loop stops at its next communication point (a run's partition in a thread:
    cosim.parallel); no signal handler is called."""
    for flag in list(_ACTIVE):
        if _THREADS.get(id(flag)) == ident and not flag[0]:
            flag[0] = signal.SIGINT


class DeferredInterrupt:
    """While FMUs run Python in this process, Ctrl-C must not land inside their code (pythonfmu
    would turn it into fmi2Fatal): SIGINT only sets a flag, and the loop raises
    KeyboardInterrupt at the next communication point. SIGTERM and SIGHUP likewise when the
    program handles them (a command line: :mod:`cosim.console`; left alone when they would end
    the process). A signal noted after the loop's last check is delivered on leaving the block
    (to the handler that was in place), never lost. Inside a command a signal that waits long
    for an FMU's call is said, and a second one ends the command at once
    (:func:`cosim.console.deferring`)."""

    def __init__(self):
        self.flag = [False]
        self._old = {}
        self._deferring = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for signum in console.TERMINATING:
                current = signal.getsignal(signum)
                if signum == signal.SIGINT or callable(current):
                    self._old[signum] = signal.signal(signum, self._handler)
            self._deferring = console.deferring()
            self._deferring.__enter__()
        _ACTIVE.append(self.flag)
        _THREADS[id(self.flag)] = threading.get_ident()
        return self.flag

    def _handler(self, signum, frame):
        if not self.flag[0]:
            console.note_signal(signum)
        self.flag[0] = signum

    def __exit__(self, exc_type, exc, tb):
        for i in range(len(_ACTIVE) - 1, -1, -1):  # (blocks of several threads interleave)
            if _ACTIVE[i] is self.flag:
                del _ACTIVE[i]
                break
        _THREADS.pop(id(self.flag), None)
        for signum, old in self._old.items():
            signal.signal(signum, old)
        if self._deferring is not None:
            self._deferring.__exit__(None, None, None)
        signum = self.flag[0]
        if signum and exc_type is not None and issubclass(exc_type, KeyboardInterrupt):
            console.note_signal(signum, acted=True)
        elif signum and exc_type is None:
            old = self._old.get(signum)
            if callable(old):
                old(signum, None)  # (e.g. raises KeyboardInterrupt)
        return False


def check_interrupt(flag, t):
    if flag[0]:
        raise KeyboardInterrupt(f"interrupted at t = {t!r}")
