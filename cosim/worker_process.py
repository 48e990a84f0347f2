"""A worker process of this master's (an isolated FMU's, :mod:`cosim.isolation`; a partition's,
:mod:`cosim.partitions`): started as ``python -m MODULE FD MASTER_PID`` with a private socket
pair (``pass_fds``: no file name another user could open), dying with the master
(PR_SET_PDEATHSIG), and the words for how it ended. One place for what both kinds share."""

import ctypes
import os
import signal
import socket
import subprocess
import sys
from multiprocessing.connection import Connection


def start(module, mark, forked=None, keep=()):
    """``(process, connection)`` of a new ``python -m module`` worker; ``mark`` is set in its
    environment (a worker of one kind never starts one of the same kind: no fork bomb, ever).
    With ``forked`` (the worker's ``serve(fd, master)``) and a process of one thread on Linux,
    the worker is a fork of this process instead (it starts in milliseconds, with this master
    imported: :func:`fork`); ``keep``: descriptors a spawned worker gets under the same numbers."""
    if os.environ.get(mark):
        raise RuntimeError(f"a worker ({mark}) does not start workers of its own kind")
    mine, theirs = socket.socketpair()
    if forked is not None and can_fork():
        return fork(forked, mark, mine, theirs), Connection(mine.detach())
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # where this cosim is imported from
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
    env[mark] = "1"
    proc = subprocess.Popen(
        [sys.executable, "-m", module, str(theirs.fileno()), str(os.getpid())],
        pass_fds=[theirs.fileno(), *keep],
        env=env,
        stdin=subprocess.DEVNULL,
    )
    theirs.close()
    return proc, Connection(mine.detach())


WORKER_NAME = b"cosim-worker"  # a forked worker's name (/proc/PID/comm; a spawned one's is python's)


def _name(name):
    try:
        ctypes.CDLL(None).prctl(15, ctypes.c_char_p(name), 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def can_fork():
    """Forking is safe here: Linux, and no other Python thread (whose locks a fork would copy held)."""
    import threading

    return sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1


def fork(serve, mark, mine, theirs):
    """A forked worker running ``serve(fd, master)``; it never returns into this process's code
    (``os._exit``: no atexit, no flushed buffers of the master's)."""
    master = os.getpid()
    pid = os.fork()
    if pid == 0:
        code = 0
        try:
            mine.close()
            os.environ[mark] = "1"
            signal.signal(signal.SIGHUP, signal.SIG_IGN)  # (the master's handlers are not the worker's)
            _name(WORKER_NAME)
            serve(theirs.detach(), master)
        except BaseException:  # noqa: BLE001 - the worker ends; the master sees its end
            code = 70
        finally:
            os._exit(code)
    theirs.close()
    return Forked(pid)


class Forked:
    """A forked worker, as much of :class:`subprocess.Popen` as the master uses."""

    def __init__(self, pid):
        self.pid = pid
        self.returncode = None

    def poll(self):
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout=None):
        import time

        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired(f"worker {self.pid}", timeout)
            time.sleep(0.005)
        return self.returncode

    def kill(self):
        if self.returncode is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def ended(proc):
    """How a worker ended: "signal SIGSEGV", "exit status 3", or "no exit status"."""
    try:
        code = proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait()
    if code is None:
        return "no exit status"
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit status {code}"


def reap(proc, conn, wait=10.0):
    """The connection closed and the process waited for (killed after ``wait`` seconds)."""
    try:
        conn.close()
    except OSError:
        pass
    try:
        proc.wait(wait)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def die_with_the_master(master):
    """In the worker: killed when the master (process ``master``) dies; exits at once when it
    died before this call. SIGINT and SIGTERM are ignored: they are the master's to act on."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the socket's end still ends the worker
        pass
    if os.getppid() != master:  # the master died before that: nothing to serve
        os._exit(0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def serve(fd, master, worker, last="close"):
    """The worker's loop: ``(method, args)`` from the master on the socket ``fd``, each answered
    with ``(ok, value or exception, worker.new_lines())``, until ``last`` or the socket's end."""
    import pickle

    die_with_the_master(master)
    conn = Connection(fd)
    while True:
        try:
            method, args = conn.recv()
        except (EOFError, OSError):
            break
        try:
            value, ok = getattr(worker, method)(*args), True
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the master
            value, ok = exc, False
            failed = getattr(worker, "failed", None)
            if failed is not None:
                failed(exc)
            try:
                pickle.dumps(exc)
            except Exception:
                value = RuntimeError(f"{type(exc).__name__}: {exc}")
        conn.send((ok, value, worker.new_lines()))
        if method == last:
            break
