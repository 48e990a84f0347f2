"""A run on several cores (``workers=N``, issue 30 item 1): the partitions of
:mod:`cosim.partitions` stepped at the same time, the first in this process, each other one by a
:class:`cosim.Simulation` of its own in a worker process (:mod:`cosim.partition_worker`; forked
where this process has one thread, else spawned) or, with ``worker_kind="thread"``, in a thread.

Whole connected groups: nothing flows between partitions within a run, so a call goes to a
worker once per ``initialize``, ``advance_to`` or ``step`` - not once per communication step -
and its rows come back once, when the result is made. One group split over processes: every
partition runs the whole control and the exchanged values cross through shared memory
(:mod:`cosim.lockstep`). Either way the rows are those of the serial run bit for bit (the columns
in its order). The variable-step mode (whole groups) makes each step's trial in every partition
and takes the error here (``trial``/``settle``). A forked worker starts in milliseconds; a spawned
one imports this master first (a few tenths of a second).

A failure in one partition is the run's failure (the earliest in time; Ctrl-C before any): the
rows kept are those every partition has. A worker that dies (an FMU that crashes it) is a
:class:`cosim.ProcessEnded` naming its components; its rows since the last call are lost with
it - an FMU that may crash belongs in ``isolation="process"``.
"""

import contextlib
import functools
import os
import queue
import signal
import threading
from dataclasses import dataclass, replace
from time import monotonic as _now

import numpy as np

from . import worker_process
from .errors import CosimError, ProcessEnded, Status, SystemDescriptionError, Terminated
from .interrupts import DeferredInterrupt, interrupt_thread
from .lockstep import Board, PeerStopped, Split
from .partitions import serial_columns, sub_run, sub_system
from .system import split_path

PARTITION_MARK = "COSIM_PARTITION_WORKER"  # set in a partition worker's environment
POLL = 0.05  # seconds between looks at a noted interrupt while the workers step
GRACE = 10.0  # seconds a worker has to stop after the master forwarded an interrupt to it
WATCH = 0.02  # seconds between looks at the workers' processes during a split run's call


@dataclass(frozen=True)
class PartitionedState:
    """What :meth:`cosim.Simulation.save_state` returns for a run on several workers: the state of
    the partition in this process and the keys of the workers' (kept there)."""

    time: float
    local: object
    keys: tuple
    owner: int
    next_step: float = 0.0  # the variable-step mode: the step the master's control proposes next
    steps: int = 0  # accepted steps so far


class _Partner:
    """A partition elsewhere (a worker process, or a thread of this one): calls sent, answers read."""

    def __init__(self, names):
        self.names = names
        self.label = f"partition ({', '.join(names)})"
        self.dead = None
        self.values = None  # the rows of its last result
        self.stats = {}
        self.posted = 0  # posted calls whose answers are not read yet (see answer)

    def answer(self, method, time, interrupted=None):
        """The answer to the last call sent: its value, or its exception raised here (the first
        failure of the calls posted before it, whose answers are read first). Waiting, a noted
        interrupt is passed on once (:meth:`interrupt`)."""
        failure = None
        while self.posted:
            self.posted -= 1
            ok, value = self._receive(method, time, interrupted)
            if not ok and failure is None:
                failure = value
        ok, value = self._receive(method, time, interrupted)
        if failure is not None:
            raise failure
        if not ok:
            raise value
        return value


class _Thread(_Partner):
    """A partition in a thread of this process (``worker_kind="thread"``: native FMUs, whose
    ctypes calls release the GIL, step at the same time; a pythonfmu FMU holds it). A noted
    interrupt reaches it through :func:`cosim.interrupts.interrupt_thread`."""

    def __init__(self, names, make):
        super().__init__(names)
        self.calls, self.answers = queue.Queue(), queue.Queue()
        self.part = _Partition(make, spins=1)
        self.proc = self  # (what the watcher polls: a thread does not die on its own)
        self.thread = threading.Thread(target=self._serve, name=f"cosim {self.label}", daemon=True)
        self.thread.start()

    def poll(self):
        return None

    def _serve(self):
        while True:
            method, args = self.calls.get()
            try:
                value, ok = getattr(self.part, method)(*args), True
            except BaseException as exc:  # noqa: BLE001 - every failure goes back to the master
                self.part.failed(exc)
                value, ok = exc, False
            self.answers.put((ok, value))
            if method == "close":
                return

    def send(self, method, *args, post=False):
        self.calls.put((method, args))
        self.posted += post

    def _receive(self, method, time, interrupted):
        told = False
        while True:
            try:
                return self.answers.get(timeout=POLL)
            except queue.Empty:
                if interrupted is not None and interrupted[0] and not told:
                    told = self.interrupt() or True

    def interrupt(self):
        interrupt_thread(self.thread.ident)

    def close(self):
        if not self.thread.is_alive():  # (closed before)
            return
        try:
            self.send("close")
            self.answer("close", None)
        except Exception:  # noqa: BLE001 - closing: the run's own error is raised already
            pass
        self.thread.join(GRACE)


class _Remote(_Partner):
    """A partition in a worker process: the calls of :class:`cosim.Simulation` it answers; a
    noted interrupt is forwarded (SIGINT) once, and a worker that does not stop within
    :data:`GRACE` seconds after it is killed."""

    def __init__(self, names, forked, keep=()):
        super().__init__(names)
        self.proc, self.conn = worker_process.start("cosim.partition_worker", PARTITION_MARK, forked=forked, keep=keep)

    def send(self, method, *args, post=False):
        """The call sent; with ``post`` its answer is read (and dropped, unless it is a failure)
        before the next awaited one."""
        if self.dead is not None:
            raise self._ended(method, None)
        self.conn.send((method, args))
        self.posted += post

    def _receive(self, method, time, interrupted):
        forwarded = None
        try:
            while not self.conn.poll(POLL):
                if interrupted is not None and interrupted[0] and forwarded is None:
                    forwarded = self.interrupt()
                if forwarded is not None and _now() - forwarded > GRACE:
                    self.proc.kill()
            ok, value, _ = self.conn.recv()
        except (EOFError, OSError):
            self.dead = worker_process.ended(self.proc)
            self.posted = 0
            raise self._ended(method, time) from None
        return ok, value

    def interrupt(self):
        if self.dead is None:
            try:
                os.kill(self.proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        return _now()

    def _ended(self, method, time):
        return ProcessEnded(
            self.label, method, Status.FATAL, time, [], f"its process died ({self.dead}); its rows are lost with it"
        )

    def close(self):
        if self.dead is None:
            try:
                self.send("close")
                self.answer("close", None)
            except Exception:  # noqa: BLE001 - closing: the run's own error is raised already
                pass
        worker_process.reap(self.proc, self.conn)


class Partitioned:
    """The partitions of one :class:`cosim.Simulation` (``sim``), driven together; ``make`` makes
    the simulation of the partition in this process (:class:`cosim.Simulation`)."""

    def __init__(self, sim, partitioning, make):
        self.sim, self.partitioning, self.make = sim, partitioning, make
        parts = partitioning.parts
        self.owner = {n: i for i, names in enumerate(parts) for n in names}
        self.columns = serial_columns(sim.resolved, sim.method)
        self.here = _Partition(make)  # the partition in this process (``local``: its simulation)
        self.local = None
        self.remotes = []
        self.first = None  # the exception of a failed call, raised again by later ones
        self.board = None  # a split run's shared memory (cosim.lockstep.Board)
        self.closed = False

    def _settings(self, i):
        """What partition ``i`` opens: its system, run and algorithm, and in a split run the
        board's (processes, width, this one, owners, descriptor)."""
        sim, names = self.sim, self.partitioning.parts[i]
        if not self.partitioning.split:
            return sub_system(sim.system, names), sub_run(sim.run, sim, sim.resolved, names), sim.algorithm, None
        board = self.board
        run = replace(
            sim.run,
            workers=1,
            worker_kind="process",
            start_time=sim.start_time,
            stop_time=sim.stop_time,
            step_size=sim.step_size,
        )
        return sim.system, run, sim.algorithm, (board.processes, board.width, i, self.owner, board.fd)

    # -- the calls ----------------------------------------------------------------------
    def initialize(self):
        parts = self.partitioning.parts
        try:
            if self.partitioning.split:
                width = len({(a.component, a.name) for a, _ in self.sim.resolved.connections})
                self.board = Board(len(parts), width)
            keep = (self.board.fd,) if self.board is not None else ()
            for i, names in enumerate(parts[1:], 1):  # started first: they boot and initialize while this process does
                if self.sim.run.worker_kind == "thread":
                    remote = _Thread(names, self.make)
                else:
                    remote = _Remote(names, functools.partial(serve, make=self.make), keep)
                self.remotes.append(remote)
                remote.send("open", *self._settings(i))
                remote.send("initialize")
            self.here.open(*self._settings(0))
            self.local = self.here.sim
            for remote in self.remotes:
                remote.answer("open", None)
        except BaseException:
            self.close()
            raise
        self.together("initialize", self.sim.start_time, sent=True)

    def together(self, method, time, *args, progress=None, sent=False):
        """``method(*args)`` on every partition at once (this one's with ``progress``; ``sent``:
        the workers have it already): the values of all, this one's first; the first failure
        (see the module's docstring) raised."""
        if self.first is not None:
            raise self.first
        for remote in self.remotes if not sent else ():
            remote.send(method, *args)
        failures, values = [], [None]
        with DeferredInterrupt() as interrupted, self._watched():
            try:
                values[0] = getattr(self.here, method)(*args, **({"progress": progress} if progress else {}))
            except BaseException as exc:
                self.here.failed(exc)
                failures.append(exc)
                if isinstance(exc, KeyboardInterrupt):
                    for remote in self.remotes:
                        remote.interrupt()
            for remote in self.remotes:
                try:
                    values.append(remote.answer(method, time, interrupted))
                except BaseException as exc:  # noqa: BLE001 - the first of them is raised
                    failures.append(exc)
        if failures:
            self.first = _first(failures)
            raise self.first
        return values

    @contextlib.contextmanager
    def _watched(self):
        """In a split run: a thread that raises the board's abort flag when a worker dies (this
        process may be waiting for its values; a dead process cannot raise the flag itself)."""
        if self.board is None or not self.remotes:
            yield
            return
        done = threading.Event()

        def watch():
            while not done.wait(WATCH):
                if any(r.proc.poll() is not None for r in self.remotes):
                    self.board.abort()
                    return

        watcher = threading.Thread(target=watch, name="cosim-partition-watch", daemon=True)
        watcher.start()
        try:
            yield
        finally:
            done.set()
            watcher.join()

    def post(self, method, *args):
        """``method(*args)`` on every partition, the workers' answers read with the next call's
        (a step's bookkeeping costs no round trip)."""
        if self.first is not None:
            raise self.first
        for remote in self.remotes:
            remote.send(method, *args, post=True)
        try:
            getattr(self.here, method)(*args)
        except BaseException as exc:
            self.here.failed(exc)
            self.first = exc
            raise

    def call(self, component, method, *args):
        """``method(*args)`` on the partition of ``component`` (a split run: on every partition,
        as every one runs the whole control: the owner's value)."""
        i = self.owner[component]
        if self.partitioning.split:
            return self.together(method, self.sim.time, *args)[i]
        if i == 0:
            return getattr(self.local, method)(*args)
        remote = self.remotes[i - 1]
        remote.send(method, *args)
        return remote.answer(method, self.sim.time)

    def save_state(self, next_step, steps):
        for remote in self.remotes:
            remote.send("save_state")
        local = self.local.save_state()
        keys = tuple(remote.answer("save_state", self.sim.time) for remote in self.remotes)
        return PartitionedState(self.local.time, local, keys, id(self.sim), next_step, steps)

    def restore_state(self, state):
        if not isinstance(state, PartitionedState) or state.owner != id(self.sim):
            raise SystemDescriptionError("restore_state", "takes a state saved by this simulation")
        for remote, key in zip(self.remotes, state.keys):
            remote.send("restore_state", key)
        self.local.restore_state(state.local)
        for remote in self.remotes:
            remote.answer("restore_state", state.time)

    @property
    def time(self):
        return self.local.time if self.local is not None else self.sim.start_time

    # -- the rows -----------------------------------------------------------------------
    def fetch(self):
        """The workers' rows and counts as they are now (a dead one's: those fetched before)."""
        if self.partitioning.split and self.first is None:
            self.together("flush", self.sim.time)  # (a set value's exchange: made by every process)
        for remote in self.remotes:
            if remote.dead is None:
                try:
                    remote.send("result")
                    remote.values, remote.stats = remote.answer("result", self.sim.time)
                except CosimError:
                    pass

    def values(self):
        """The rows every partition has, the columns in the serial run's order."""
        local = self.local.recorder.values() if self.local is not None and self.local.recorder is not None else None
        parts = [local] + [r.values for r in self.remotes]
        if any(p is None for p in parts):
            parts = [p for p in parts if p is not None][:1]
            n = 0
        else:
            n = _common_rows(parts)
        by_name, comps = {}, list(self.sim.resolved.components)
        for i, p in enumerate(parts):  # a column from the partition of its component (split: all have it)
            for name in p.dtype.names[1:]:
                if name not in by_name or self.owner.get(split_path(name, "column", comps)[0]) == i:
                    by_name[name] = p
        names = [c for c in self.columns if c in by_name]
        out = np.empty(n, dtype=[("time", np.float64)] + [(c, by_name[c].dtype[c]) for c in names])
        out["time"] = parts[0]["time"][:n] if parts else []
        for c in names:
            out[c] = by_name[c][c][:n]
        return out

    def stats(self):
        """The partitions' counts added up (steps: the grid's, once)."""
        stats = dict(self.local.result().stats) if self.local is not None and self.local.recorder is not None else {}
        summed = ("events", "early_returns", "loop_solves", "loop_sweeps")
        summed += () if self.partitioning.split else ("do_step_calls",)  # (split: this one counts all)
        for remote in self.remotes:
            for key, value in remote.stats.items():
                if key in summed:
                    stats[key] = stats.get(key, 0) + value
                elif key == "loop_sweeps_max":
                    stats[key] = max(stats.get(key, 0), value)
        stats["workers"] = len(self.partitioning.parts)
        stats["partitions"] = [list(p) for p in self.partitioning.parts]
        return stats

    def close(self):
        if self.closed:
            return
        self.closed = True
        try:
            if self.local is not None:
                self.local.close()
        finally:
            for remote in self.remotes:
                remote.close()
            for board in (self.board, self.here.board):
                if board is not None:
                    board.close()


def _common_rows(parts):
    """How many rows every partition has on the same times (a run ended by an FMU can leave one
    partition a last row at its end that the others do not have)."""
    n = min(len(p) for p in parts)
    time = parts[0]["time"]
    while n and any(p["time"][n - 1] != time[n - 1] for p in parts[1:]):
        n -= 1
    return n


def _first(failures):
    """The failure to raise: Ctrl-C before any, else the earliest in time (the partitions' order
    on a tie), a worker's death after the FMUs' own."""
    for exc in failures:
        if isinstance(exc, KeyboardInterrupt):
            return exc
    failures = [e for e in failures if not isinstance(e, PeerStopped)] or failures

    def when(exc):
        t = getattr(exc, "time", None)
        return (isinstance(exc, ProcessEnded), t if isinstance(t, float) else float("inf"))

    timed = [e for e in failures if isinstance(e, (CosimError, Terminated))]
    return min(timed, key=when) if timed else failures[0]


class _Partition:
    """The partition's simulation and the calls the master sends (each a method of this class)."""

    def __init__(self, make, spins=None):
        self.make = make
        self.spins = spins  # a split run's reads of the board between yields (None: the default)
        self.sim = None
        self.states = {}
        self.pending = None  # the trial of the variable-step mode, until it is settled
        self.board = None  # a split run's shared memory, mapped here

    def open(self, system, run, algorithm, split=None):
        self.sim = self.make(system, run=run, algorithm=algorithm)
        if split is not None:
            processes, width, me, owner, fd = split
            self.board = Board(processes, width, fd=fd)
            self.sim.use_split(Split(self.board, me, owner, self.spins))
        return None

    def failed(self, exc):
        """A call failed here: a split run's other processes stop waiting for this one (unless
        an FMU here ended the run and this process made the last exchange: the others record it
        and stop on their own)."""
        split = getattr(self.sim, "_split", None)
        if self.board is None or isinstance(exc, PeerStopped):  # (another's stop: nothing to tell)
            return
        if not (isinstance(exc, Terminated) and split is not None and split.made_last):
            self.board.abort()

    def flush(self):
        if self.sim is not None and self.sim._state == "running":
            self.sim._flush()

    def initialize(self):
        self.sim.initialize()
        return self.sim.time

    def advance_to(self, t, progress=None):
        return self.sim.advance_to(t, progress)

    def step(self):
        return self.sim.step()

    def get(self, path):
        return self.sim.get(path)

    def set(self, path, value):
        self.sim.set(path, value)

    def save_state(self):
        key = len(self.states) + 1
        self.states[key] = self.sim.save_state()
        return key

    def restore_state(self, key):
        self.sim.restore_state(self.states[key])

    def result(self):
        res = self.sim.result()
        return res.values, dict(res.stats)

    # the variable-step mode: the master takes the error over every partition's values
    def trial(self, t, H, at_floor):
        """Step doubling's trial (:meth:`cosim.Simulation._trial`): the names of the observed
        values, the values after two steps H/2 (None: an FMU discarded) and after one step H."""
        sim = self.sim
        sim._flush()
        insts = list(sim.instances.values())
        states, group, small, big = sim._trial(insts, t, H, at_floor)
        self.pending = (insts, states, group, t)
        return sim._observed_names(), small, big

    def settle(self, accepted, t_new, kept):
        """The trial settled as the master judged it: rolled back, or accepted at ``t_new`` (its
        row recorded when ``kept``)."""
        sim = self.sim
        insts, states, group, t = self.pending
        self.pending = None
        sim._settle(insts, states, group, t, accepted)
        if accepted:
            sim.time = t_new
            sim.stats["steps"] += 1
            sim._kept_now = kept
            if kept:
                sim.recorder.add_from_scratch(t_new)

    def close(self):
        if self.sim is not None:
            self.sim.close()

    def new_lines(self):
        return []


def serve(fd, master, make):
    """A partition worker's loop (spawned: ``python -m cosim.partition_worker``; or forked):
    the calls of :class:`_Partition` on a simulation made by ``make`` (:class:`cosim.Simulation`)."""
    worker_process.serve(fd, master, _Partition(make))
