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

PR_SET_PDEATHSIG = 1        # <linux/prctl.h>


def _die_with_parent(parent):
    """In each helper, first: it gets SIGKILL when its parent dies (Linux: PR_SET_PDEATHSIG;
    elsewhere a thread that watches the parent), so that no helper outlives ``kill -9`` of
    the command, nor blocks on a pipe nobody reads any more."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    else:                                           # pragma: no cover - Linux here
        def watch():
            while os.getppid() == parent:
                time.sleep(0.2)
            os._exit(1)
        threading.Thread(target=watch, daemon=True, name="watch parent").start()
    if os.getppid() != parent:                      # the parent died before the line above
        os._exit(1)


def hold_interrupts():
    """Block SIGINT in this thread until the returned ``release()`` is called (later calls do
    nothing). Threads and processes started meanwhile inherit the blocked mask and never see a
    Ctrl-C; one pressed meanwhile stays pending and is raised here at ``release()``."""
    block = getattr(signal, "pthread_sigmask", None)
    if block is None:                               # pragma: no cover - POSIX here
        return lambda: None
    block(signal.SIG_BLOCK, {signal.SIGINT})
    done = []

    def release():
        if not done:
            done.append(True)
            block(signal.SIG_UNBLOCK, {signal.SIGINT})
    return release


def start(workers=1):
    """A process pool of ``workers`` helpers (fork where the platform has it), started now,
    with Ctrl-C held back meanwhile: a Ctrl-C in the middle of the fork would land in the
    interpreter's at-fork hooks (printed, then ignored); held, it is raised right after.
    The helpers inherit the held Ctrl-C and keep it held: their parent stops them."""
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context(method),
        initializer=_die_with_parent, initargs=(os.getpid(),))
    release = hold_interrupts()
    try:
        # forks the helpers now (a fork context starts them all inside submit); not waited
        # for: waiting here with Ctrl-C held let a Ctrl-C end the process by the signal after
        # it had said "interrupted" (exit -2 instead of 130, measured in 4 of 20 tries)
        pool.submit(int)
    finally:
        release()
    return pool


def stop(pool, timeout=5.0):
    """Stop ``pool`` now: nothing pending starts, what runs is killed (a reference crawling
    along an escaping state would otherwise be waited for), the helpers are reaped."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        try:
            p.kill()
        except (OSError, ValueError):
            pass
    for p in processes:
        p.join(timeout)
