"""One connected group over several processes (issue 30 item 1, the "split" partitioning of
:mod:`cosim.partitions`): every process runs the whole co-simulation's control - the same
steps, the same exchanges in the same order, the same decisions - but makes the FMI calls of its
own components only; the other components are :class:`Proxy` instances there. The exchanged
values cross between processes through shared memory (:class:`Board`), not pickles:

* an exchange op (a get, a set, a loop) of one's own component runs, and the row slots it wrote
  are published to the board (:meth:`Split.publish`: copied there, the process's progress
  counter advanced to that op);
* an op of another process's component that writes slots waits until that process's progress
  has passed it and copies its slots from the board into the row (:meth:`Split.fetch`); one that
  writes none (a set) is that process's alone;

so every process's row is the serial run's row, value for value, at every exchange, and the
doSteps of a communication step run at the same time (they all start from the inputs set at its
start). Every exchange is an epoch; the board keeps two rows (even and odd epochs) and a process
starts epoch E only when every other has started E - 1 (it has finished reading E - 2), so a
slow reader never sees a later value. A failure anywhere raises the board's abort flag: the
others stop at their next wait (:class:`PeerStopped`), and the failure itself is the run's. An
FMU that ends the run at the end of its step gets the serial run's last row: its process makes
the final exchange at that time (its ops but the sets into it) marked as the last, and every
process records that row and stops.
"""

import ctypes
import mmap
import os
import time

from .errors import CosimError, Status

SPINS = 2000  # reads of a counter before each yield of the processor while waiting
SPAN = 1 << 20  # progress = epoch * SPAN + op index + 1 (an exchange has fewer ops than this)
_WORD = 8


class PeerStopped(Exception):
    """Raised in a process whose wait ended because another one failed (never the run's error:
    the other's failure is)."""


class Board:
    """The shared memory of a split run: per process its started epoch and its progress, the
    abort flag, and two rows of ``width`` doubles. Made in the master from a memfd (no name in a
    file system another user could open), mapped again in each process from the descriptor (a
    forked worker inherits it, a spawned one gets it under the same number): each mapping has a
    descriptor of its own (``fd`` is duplicated)."""

    def __init__(self, processes, width, fd=None):
        self.processes, self.width = processes, width
        self.size = _WORD * (2 * processes + 2 + 2 * max(width, 1))
        self.fd = os.dup(fd) if fd is not None else os.memfd_create("cosim-board", os.MFD_CLOEXEC)
        if fd is None:
            os.ftruncate(self.fd, self.size)
        self.map = mmap.mmap(self.fd, self.size)
        base = ctypes.addressof(ctypes.c_char.from_buffer(self.map))
        self.base = base
        self.started = (ctypes.c_int64 * processes).from_address(base)
        self.progress = (ctypes.c_int64 * processes).from_address(base + _WORD * processes)
        self.aborted = ctypes.c_int64.from_address(base + _WORD * 2 * processes)
        self.last = ctypes.c_int64.from_address(base + _WORD * (2 * processes + 1))  # the last exchange's epoch
        self.rows = base + _WORD * (2 * processes + 2)

    def row(self, epoch):
        return self.rows + (epoch & 1) * _WORD * max(self.width, 1)

    def abort(self):
        self.aborted.value = 1

    def close(self):
        """Unmapped and its descriptor closed (in this process; the memory goes with the last)."""
        del self.started, self.progress, self.aborted, self.last
        try:
            self.map.close()
        except BufferError:  # (a ctypes view still alive: the mapping goes with the process)
            pass
        os.close(self.fd)


class Split:
    """Process ``me``'s side of the board for the exchanges of one run (every exchange of the
    run shares its epoch count)."""

    def __init__(self, board, me, owner, spins=None):
        self.board, self.me = board, me
        self.spins = SPINS if spins is None else spins  # (threads of one process: 1, to yield the GIL)
        self.owner = owner  # component name -> process
        self.epoch = 0
        self.made_last = False  # this process made the run's last exchange (Exchange.final)

    def mine(self, component):
        return self.owner[component] == self.me

    def last_now(self):
        """Whether this exchange is the run's last: an FMU of another process ended the run at
        its time (that process makes the final exchange, :meth:`cosim.exchange.Exchange.final`)."""
        return self.board.last.value == self.epoch

    def stop_after_last(self):
        if self.board.last.value == self.epoch:
            raise PeerStopped("another process's FMU ended the run at this exchange's time")

    def begin(self):
        """A new exchange (epoch): waits until every process has started the one before."""
        self.epoch += 1
        b = self.board
        b.started[self.me] = self.epoch
        need = self.epoch - 1
        for p in range(b.processes):
            if b.started[p] < need:
                self._wait(lambda p=p: b.started[p] >= need)

    def publish(self, index, row, ranges):
        """Op ``index`` of this exchange done here: its slots (``ranges``: (first, count)) to the
        board."""
        board = self.board.row(self.epoch)
        for first, n in ranges:
            ctypes.memmove(board + first * _WORD, row + first * _WORD, n * _WORD)
        self.board.progress[self.me] = self.epoch * SPAN + index + 1

    def fetch(self, index, row, owner, ranges):
        """Op ``index`` of this exchange done by process ``owner``: its slots from the board."""
        b, mark = self.board, self.epoch * SPAN + index + 1
        if b.progress[owner] < mark:
            self._wait(lambda: b.progress[owner] >= mark)
        board = b.row(self.epoch)
        for first, n in ranges:
            ctypes.memmove(row + first * _WORD, board + first * _WORD, n * _WORD)

    def _wait(self, done):
        aborted = self.board.aborted
        spins = 0
        while not done():
            if aborted.value:
                raise PeerStopped("another process of the run stopped")
            spins += 1
            if spins >= self.spins:
                spins = 0
                time.sleep(0)


def _ok(*args):
    return 0


class Proxy:
    """Another process's component, as the instances of this process see it: its FMI calls do
    nothing here (its owner makes them), its values come from the board through the exchange;
    a recorded variable of it reads as a placeholder here (the result takes the owner's)."""

    raw_do_step_args = ()
    terminate_flag = event_flag = early_flag = None
    handle = 0
    fatal = False
    initialized = True
    events = 0

    def __init__(self, rc, version):
        self.name, self.md, self.version = rc.name, rc.model_description, version
        fmi3 = version == "3.0"
        self.GET_REAL, self.SET_REAL = ("fmi3GetFloat64", "fmi3SetFloat64") if fmi3 else ("fmi2GetReal", "fmi2SetReal")
        self.log = []
        self.get_real = self.set_real = self.raw_do_step = self.do_step = _ok

    def value_args(self, n):
        return (n,) if self.version == "3.0" else ()

    def typed_raw(self, typ, direction):
        ctype = ctypes.c_int64 if typ in ("Int64", "UInt64") else ctypes.c_double
        return _ok, ctype, f"{typ} ({direction}, another process's)"

    def setup_experiment(self, *args):
        pass

    def set_value(self, var, value, t):
        pass

    def enter_initialization_mode(self, t):
        pass

    def exit_initialization_mode(self, t):
        pass

    def get_value(self, var, t):
        return "" if var.type == "String" else (False if var.type == "Boolean" else 0)

    def get_values(self, var, n, t):
        return [self.get_value(var, t)] * n

    def get_state(self, t):
        return None

    def set_state(self, state, t):
        pass

    def free_state(self, state, t):
        pass

    def step_failed(self, status, t, h):  # (never: its doStep here does nothing)
        raise CosimError(self.name, "doStep", Status.ERROR, t, [], "a proxy does not step")

    def fail(self, function, status, t, detail=""):
        raise CosimError(self.name, function, status, t, [], detail)

    def close(self):
        return []
