"""The helper processes of ``cstr-cosim run`` (references and figures meanwhile): forked
before any FMU is loaded, dying with their parent, and stopped, not waited for, when the
command fails or is interrupted."""

import concurrent.futures
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time

from cosim.console import hold_interrupts

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with_parent(parent):
    """In each helper, first: it gets SIGKILL when its parent dies (Linux: PR_SET_PDEATHSIG;
    elsewhere a thread that watches the parent), so that no helper outlives ``kill -9`` of
    the command, nor blocks on a pipe nobody reads any more."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    else:  # pragma: no cover - Linux here

        def watch():
            while os.getppid() == parent:
                time.sleep(0.2)
            os._exit(1)

        threading.Thread(target=watch, daemon=True, name="watch parent").start()
    if os.getppid() != parent:  # the parent died before the line above
        os._exit(1)


def start(workers=1):
    """A process pool of ``workers`` helpers (fork where the platform has it), started now,
    with Ctrl-C held back meanwhile: a Ctrl-C in the middle of the fork would land in the
    interpreter's at-fork hooks (printed, then ignored); held, it is raised right after.
    The helpers inherit the held Ctrl-C and keep it held: their parent stops them."""
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context(method),
        initializer=_die_with_parent,
        initargs=(os.getpid(),),
    )
    release = hold_interrupts()  # (cosim.console)
    try:
        # forks the helpers now (a fork context starts them all inside submit); not waited
        # for: waiting here with Ctrl-C held let a Ctrl-C end the process by the signal after
        # it had said "interrupted" (exit -2 instead of 130, measured in 4 of 20 tries)
        pool.submit(int)
        release()  # a signal held meanwhile is raised here: the pool is stopped
    except BaseException:
        release()
        stop(pool)
        raise
    return pool


def stop(pool, timeout=5.0):
    """Stop ``pool`` now: nothing pending starts, what runs is killed (a reference crawling
    along an escaping state would otherwise be waited for), the helpers are reaped."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    results = getattr(pool, "_result_queue", None)  # (shutdown forgets it)
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        try:
            p.kill()
        except (OSError, ValueError):
            pass
    for p in processes:
        p.join(timeout)
    _end_result_pipe(results)


def _end_result_pipe(queue):
    """After the helpers are killed: close this process's end of their result pipe, so that
    the pool's manager thread, when a helper was killed in the middle of sending a result,
    reads the end of the pipe (the pool is broken) instead of waiting for the rest for ever -
    and with it the interpreter's exit, which joins that thread (a hang measured after Ctrl-C
    at ~0.7 s of `cstr-cosim run`, 1 in 20 tries)."""
    writer = getattr(queue, "_writer", None)
    if writer is not None:
        try:
            writer.close()
        except OSError:
            pass


class Job:
    """One call shared with the helper: ``future`` is set once it is handed to the helper;
    ``on_done(job)`` runs (in the feeding thread) when the helper has done it."""

    def __init__(self, fn, args, on_done=None):
        self.fn, self.args, self.on_done = fn, args, on_done
        self.future = None


# the interpreter's switch interval while work is shared: this process's main thread computes
# without pause, and every system call of the threads that talk to the helper (the result's
# pipe, moving a finished set into place) waited a whole interval (5 ms by default) to get the
# interpreter back - 0.2 to 0.45 s per job measured, while the helper waited for its next job
SWITCH_INTERVAL = 0.0002


class SharedWork:
    """Jobs that this process and one helper share. The helper is handed one job at a time,
    the one added last first, and the next only when it has finished the last; every job not
    handed to it yet is done here by :meth:`take`. (Handed all at once, a process pool marks
    the queued jobs as running: none of them could be done here any more, and this process
    waited for references the helper had not started.)"""

    def __init__(self, pool):
        self._pool = pool
        self._cond = threading.Condition()
        self._pending = []
        self._closed = False
        self._interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL)
        self._thread = threading.Thread(target=self._feed, name="feed the helper", daemon=True)
        self._thread.start()

    def add(self, fn, *args, on_done=None):
        job = Job(fn, args, on_done)
        with self._cond:
            self._pending.append(job)
            self._cond.notify()
        return job

    def take(self, job):
        """The result of ``job``: computed here if the helper has not been handed it, else the
        helper's (its exception raised here)."""
        with self._cond:
            here = job.future is None
            if here:
                self._pending.remove(job)
        return job.fn(*job.args) if here else job.future.result()

    def wait(self, job):
        """The result of ``job`` from the helper, waiting for it to be handed (it is next when
        nothing was added after it); computed here only when the helper can take nothing more
        (closed, or its pool broken)."""
        import concurrent.futures.process

        with self._cond:
            while job.future is None and not self._closed:
                self._cond.wait()
        if job.future is None:
            return self.take(job)
        try:
            return job.future.result()
        except concurrent.futures.process.BrokenProcessPool:
            return job.fn(*job.args)

    def pending(self):
        """How many jobs the helper has not been handed."""
        with self._cond:
            return len(self._pending)

    def handed(self, job):
        return job.future is not None

    def close(self):
        """Hand nothing more to the helper (what is pending stays for :meth:`take`)."""
        with self._cond:
            if self._interval is not None:
                sys.setswitchinterval(self._interval)
                self._interval = None
            self._closed = True
            self._cond.notify_all()

    def _feed(self):
        done = None  # a finished job whose on_done has not run
        while True:
            with self._cond:
                while not self._pending and not self._closed:
                    self._cond.wait()
                job = None if self._closed else self._pending.pop()
                if job is not None:
                    try:
                        job.future = self._pool.submit(job.fn, *job.args)
                    except RuntimeError:  # the pool is shut down: the rest is done here
                        self._pending.append(job)
                        self._closed = True
                        job = None
                    self._cond.notify_all()  # (wait: handed, or no helper any more)
            if done is not None:  # after the helper has its next job
                done.on_done(done)
                done = None
            if job is None:
                return
            concurrent.futures.wait([job.future])
            if job.on_done is not None and not job.future.cancelled() and job.future.exception() is None:
                done = job
                if not self._pending:  # nothing to hand first
                    done.on_done(done)
                    done = None
