"""The console of a command line built on cosim: exit statuses, one-line usage errors, the
version, output that survives a closed pipe, progress on a terminal and in logs, one-line
errors, and Ctrl-C - noted from the first line of a ``python -m`` entry point (:func:`start`),
deferred while arguments are parsed and modules imported, then one line and exit status 130
(:func:`command_main`). Used by ``python -m cosim`` (:mod:`cosim.cli`) and by applications
on cosim; it imports nothing beyond the standard library, and little of it before use.

A ``python -m`` entry point (``__main__``) installs, before any import, a handler of SIGINT,
SIGTERM and SIGHUP that only notes the signal (with the interpreter's own ``_signal``; it cannot live in a module it
would have to import first), then calls :func:`start`; :func:`defer_interrupts` adopts what
it noted when the command's ``main()`` takes over. Importing this module changes no signal
handler.
"""

import contextlib
import os
import signal
import sys
import threading
from typing import Any

EARLY = None  # ((handler,), noted signals) of start's handler until defer_interrupts takes over


def start(module, handler, pressed):
    """A ``python -m`` entry point: import ``module`` and exit with its ``main()``.
    ``handler``: the early handler its ``__main__`` installed for SIGINT, SIGTERM and SIGHUP
    (those not ignored; None when none was), ``pressed``: the list it appends to."""
    global EARLY
    if handler is not None:
        EARLY = ((handler,), pressed)
    import importlib

    cli = importlib.import_module(module)
    status = cli.main()
    # A KeyboardInterrupt that crossed an exec() of a string on its way to main() (the
    # dataclasses, namedtuples and the FMU guard's code made that way) stays recorded in the
    # interpreter as unhandled (_Py_UnhandledKeyboardInterrupt, set by PyRun_StringFlags),
    # and Py_RunMain then ends a `python -m` process by SIGINT after it exited with the
    # status: exit -2 after "interrupted" (measured, 1 in 100 Ctrl-Cs of cstr-cosim run). An
    # exec() of a string that does not raise clears the record.
    exec("pass")
    sys.exit(status)


EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPT = 0, 1, 2, 130


def package_version(package):
    """The installed version of the distribution that installs the import name ``package``; in
    a source tree that is not installed, the version in the tree's pyproject.toml, marked so."""
    from importlib import metadata

    for distribution in metadata.packages_distributions().get(package, ()):
        try:
            return metadata.version(distribution)
        except metadata.PackageNotFoundError:
            pass
    try:
        import importlib.util
        import tomllib
        from pathlib import Path

        spec = importlib.util.find_spec(package)
        for folder in Path(spec.origin).resolve().parents:
            if (folder / "pyproject.toml").is_file():
                project = tomllib.loads((folder / "pyproject.toml").read_text("utf-8"))["project"]
                return f"{project['version']} (source tree, not installed)"
    except (OSError, ValueError, KeyError, TypeError, AttributeError, ImportError):
        pass
    return "unknown (not installed)"


def parser_class(name):
    """An ArgumentParser (and its subparsers) whose usage errors are one line on stderr,
    ``NAME: error: MESSAGE (see PROG --help)``, exit status 2."""
    import argparse

    class OneLineErrors(argparse.ArgumentParser):
        def error(self, message):
            self.exit(EXIT_USAGE, f"{name}: error: {message} (see '{self.prog} --help')\n")

    return OneLineErrors


def add_global_options(parser, *, sub, prog, version):
    """``--quiet``, ``--verbose`` and ``--version`` on the top-level parser (``sub=False``:
    the defaults) and on every subcommand (``sub=True``: defaults suppressed, so a value given
    after the command overrides the top-level one only when it is given)."""
    import argparse

    off = argparse.SUPPRESS if sub else False
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        default=off,
        help="no progress and no chatter: only errors and the results",
    )
    group.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        default=off,
        help="more detail: progress from the start, warnings, full tracebacks of unexpected errors",
    )
    parser.add_argument("--version", action="version", version=f"{prog} {version}", help="print the version and exit")
    return group


class _BarLine:
    """The stream holding an unfinished progress bar (a line without its newline), if any."""

    stream = None

    @classmethod
    def end(cls):
        if cls.stream is not None:
            stream, cls.stream = cls.stream, None
            try:
                stream.write("\n")
                stream.flush()
            except (OSError, ValueError):
                pass


class PipeSafe:
    """A text stream whose reader may go away (``| head``): on a broken pipe the rest of the
    output is dropped (the descriptor is pointed at os.devnull, as the Python documentation
    on SIGPIPE advises) and the program carries on; no BrokenPipeError reaches anyone."""

    def __init__(self, stream):
        self._stream = stream
        self.dropped = False

    def write(self, text):
        if self.dropped:
            return len(text)
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._drop()
            return len(text)

    def flush(self):
        if self.dropped:
            return
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._drop()

    def _drop(self):
        self.dropped = True
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, self._stream.fileno())
            finally:
                os.close(devnull)
        except (OSError, ValueError, AttributeError):  # not a file descriptor (e.g. captured)
            pass

    def __getattr__(self, name):
        return getattr(self._stream, name)


@contextlib.contextmanager
def safe_streams():
    """sys.stdout and sys.stderr as :class:`PipeSafe` streams, flushed and restored at the end."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (s if s is None or isinstance(s, PipeSafe) else PipeSafe(s) for s in saved)
    try:
        yield
    finally:
        _BarLine.end()
        for s in (sys.stdout, sys.stderr):
            if s is not None:
                try:
                    s.flush()
                except (OSError, ValueError):
                    pass
        sys.stdout, sys.stderr = saved


def say(line):
    """One line on stderr (after an unfinished progress bar); never raises."""
    _BarLine.end()
    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError, AttributeError):
        pass


_said = {"interrupted": False}

# SIGTERM and SIGHUP end a command as Ctrl-C does (the rows so far kept, temporary folders
# removed), with the exit status 128 + the signal's number
TERMINATING = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))
_received: list[int] = []  # the terminating signals the command received, first first
_abort: dict[str, Any] = {"line": None, "lock": threading.Lock(), "last_words": [], "always": [], "acted": False}


def signal_name(signum):
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def note_signal(signum, acted=False):
    """Record a terminating signal (its exit status is the command's, see :func:`exit_status`);
    ``acted``: a KeyboardInterrupt was raised for it (a further signal ends the command at once)."""
    _received.append(signum)
    if acted:
        _abort["acted"] = True


def exit_status():
    """128 + the first terminating signal received (130 for Ctrl-C, 143 SIGTERM, 129 SIGHUP)."""
    return 128 + _received[0] if _received else EXIT_INTERRUPT


def _by_signal(line):
    """``line`` ("NAME: interrupted ...") naming the signal when it was not Ctrl-C."""
    if _received and _received[0] != signal.SIGINT:
        return line.replace("interrupted", f"interrupted by {signal_name(_received[0])}", 1)
    return line


def interrupted(line, command):
    """After Ctrl-C (or SIGTERM, SIGHUP): say ``line`` (once); for a command (not main([...])
    in-process) a further signal, also during the interpreter's shutdown, ends the process at
    once. Returns the exit status."""
    if command:
        exit_silently_on_interrupt(line)
    if not _said["interrupted"]:
        _said["interrupted"] = True
        say(_by_signal(line))
    return exit_status()


def _set_handler(signum, handler):
    """Install ``handler`` for ``signum`` unless the signal is ignored (a background job,
    nohup) or this is not the main thread; returns the previous handler, or None when
    nothing was installed."""
    try:
        if signal.getsignal(signum) is signal.SIG_IGN:
            return None
        return signal.signal(signum, handler)
    except (ValueError, OSError, TypeError):
        return None


def _sigint_handler(handler):
    return _set_handler(signal.SIGINT, handler)


@contextlib.contextmanager
def last_words(fn):
    """While the block runs, a command ended at once (a second signal, :func:`abort`) first
    calls ``fn()`` (from any thread; it must be quick and safe against the running code, e.g.
    write the rows so far under a lock); the text it returns, if any, goes into the last line.
    Nested blocks: the innermost first."""
    _abort["last_words"].append(fn)
    try:
        yield fn
    finally:
        with contextlib.suppress(ValueError):
            _abort["last_words"].remove(fn)


def always_at_abort(fn):
    """``fn()`` runs at every :func:`abort`, after the last words (e.g. removing temporary folders)."""
    _abort["always"].append(fn)


def abort(line=None):
    """End the process now (a second signal): the last words, then :func:`always_at_abort`,
    the line, and ``os._exit`` with :func:`exit_status` - no interpreter shutdown, whose joins
    would wait for what is stuck (an FMU's call). Safe from any thread; the first caller wins."""
    if not _abort["lock"].acquire(blocking=True):  # pragma: no cover
        return
    try:
        texts = []
        for fn in list(reversed(_abort["last_words"])) + list(_abort["always"]):
            try:
                text = fn()
            except BaseException:  # noqa: B036 - exiting anyway
                text = None
            if text:
                texts.append(text)
        line = line or _abort["line"]
        if line and not _said["interrupted"]:
            line += "; stopped at once"
            _said["interrupted"] = True
            try:
                os.write(2, ("\n" + _by_signal("; ".join([line] + texts)) + "\n").encode())
            except OSError:
                pass
        elif texts:
            with contextlib.suppress(OSError):
                os.write(2, ("; ".join(texts) + "\n").encode())
    finally:
        os._exit(exit_status())  # whatever went wrong above


_lost = {"again": False, "hook": None}


def _raise_interrupt(signum, frame):
    """A command's handler of SIGINT, SIGTERM and SIGHUP: the first raises KeyboardInterrupt
    (the command stops as for Ctrl-C), a further one ends the process at once (:func:`abort`).
    A KeyboardInterrupt the interpreter swallowed (see :func:`_unraisable`) is raised again."""
    if _lost["again"]:
        _lost["again"] = False
        if _said["interrupted"]:  # the command has stopped meanwhile (another KeyboardInterrupt)
            return
        raise KeyboardInterrupt
    if _abort["acted"]:
        abort()
    note_signal(signum, acted=True)
    if _lost["hook"] is None:
        _lost["hook"] = sys.unraisablehook
        sys.unraisablehook = _unraisable
    raise KeyboardInterrupt


def _unraisable(unraisable):
    """A signal handler runs wherever the main thread is, also inside a weakref callback or a
    ``__del__`` (e.g. importlib's module-lock callback), where the interpreter prints an
    exception ("Exception ignored in ...") and carries on as if nothing had come. Our
    KeyboardInterrupt lost there is delivered again once the callback is over: a new thread
    trips the signal (``_thread.interrupt_main``; tripped from the main thread it would be
    handled at once, inside this hook, and lost again); anything else goes to the previous hook."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt) and _received and _abort["acted"]:
        import _thread

        if _said["interrupted"]:  # the command has stopped already: nothing to deliver
            return
        _lost["again"] = True
        try:
            _thread.start_new_thread(_redeliver, (_received[-1],))
        except RuntimeError:  # pragma: no cover - no new threads (shutdown)
            pass
        return
    (_lost["hook"] or sys.__unraisablehook__)(unraisable)


def _redeliver(signum):
    """(In a new thread) the lost KeyboardInterrupt's signal tripped again, unless the command
    has stopped meanwhile."""
    import _thread

    if _lost["again"] and not _said["interrupted"]:
        _thread.interrupt_main(signum)


def exit_silently_on_interrupt(line=None):
    """A terminating signal from now on: write ``line`` (unless said already) and end the
    process with its status (:func:`abort`: the last words, temporary folders removed),
    without the interpreter's shutdown (whose joins and atexit handlers would print
    tracebacks when interrupted)."""
    if line:
        _abort["line"] = line

    def now(signum=None, frame=None):
        if signum is not None and not _received:
            note_signal(signum)
        abort(line)

    for signum in TERMINATING:
        _set_handler(signum, now)
    return now


def defer_interrupts(line, command=False):
    """Note a terminating signal (Ctrl-C, SIGTERM, SIGHUP) instead of raising it (a second
    one ends the process, saying ``line``) until the returned ``resume()`` is called: it puts
    back the previous handlers (``command``: :func:`_raise_interrupt`, a command's own) and
    tells whether a signal came meanwhile (later calls: False). For argument parsing and
    imports: an import cut by KeyboardInterrupt can leave a C extension half-initialised,
    whose later errors no longer look like Ctrl-C."""
    global EARLY
    noted = []

    def note(signum, frame):
        if noted:
            exit_silently_on_interrupt(line)(signum)
        noted.append(signum)
        note_signal(signum)

    previous = {signum: _set_handler(signum, note) for signum in TERMINATING}
    if EARLY is not None and any(h in EARLY[0] for h in previous.values()):
        # started by `python -m` (start): take over its signals, and restore the interpreter's
        # own handlers in the end, not the early ones
        handlers, pressed = EARLY
        EARLY = None
        for signum, handler in previous.items():
            if handler in handlers:
                previous[signum] = signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL
        for signum in pressed:
            note(signum, None)

    def resume():
        for signum, handler in list(previous.items()):
            if handler is not None:
                with contextlib.suppress(ValueError, OSError, TypeError):
                    signal.signal(signum, _raise_interrupt if command else handler)
        previous.clear()
        pressed = bool(noted)
        if pressed:
            _abort["acted"] = True  # (the caller raises KeyboardInterrupt)
        noted.clear()
        return pressed

    return resume


def hold_interrupts():
    """Block the terminating signals (SIGINT, SIGTERM, SIGHUP) in this thread until the
    returned ``release()`` is called (later calls do nothing). Threads and processes started
    meanwhile inherit the blocked mask and never see them; one sent meanwhile stays pending
    and is raised here at ``release()``."""
    block = getattr(signal, "pthread_sigmask", None)
    if block is None:  # pragma: no cover - POSIX here
        return lambda: None
    block(signal.SIG_BLOCK, set(TERMINATING))
    done = []

    def release():
        if not done:
            done.append(True)
            block(signal.SIG_UNBLOCK, set(TERMINATING))

    return release


# --- a signal while an FMU's call runs (the main thread may be in C code for minutes) --------

NOTICE_AFTER = 1.0  # seconds a signal may wait for an FMU's call before the command says so
_deferring = {"depth": 0, "seen": 0, "timer": None, "name": None, "said": False, "lock": threading.Lock()}


@contextlib.contextmanager
def deferring():
    """The block runs FMU code in which a signal is only noted (cosim's master acts on it at
    the next communication point). For a command (:func:`watch_signals`), a signal not acted
    on within :data:`NOTICE_AFTER` seconds makes it say once that it waits for the FMU's
    call, and a second signal meanwhile ends it at once (:func:`abort`, the rows so far kept)."""
    d = _deferring
    with d["lock"]:
        d["depth"] += 1
        d["seen"] = 0
    try:
        yield
    finally:
        with d["lock"]:
            d["depth"] -= 1
            d["seen"] = 0
            if d["timer"] is not None:
                d["timer"].cancel()
                d["timer"] = None


def _notice():
    d = _deferring
    with d["lock"]:
        if d["said"] or not d["depth"] or not d["seen"]:
            return
        d["said"] = True
    say(f"{d['name']}: waiting for an FMU's call to return (Ctrl-C again stops at once, keeping the rows so far)")


def _seen_while_deferring(signum):
    d = _deferring
    with d["lock"]:
        if not d["depth"]:
            return  # the main thread acts on it itself
        d["seen"] += 1
        note_signal(signum)
        if d["seen"] == 1:
            d["timer"] = threading.Timer(NOTICE_AFTER, _notice)
            d["timer"].daemon = True
            d["timer"].start()
            return
    abort()


def watch_signals(name):
    """For a command: a thread that sees every terminating signal at once, through the
    interpreter's wakeup fd, also while the main thread is inside an FMU's call (where no
    Python signal handler can run until the call returns); see :func:`deferring`."""
    _deferring["name"] = name
    try:
        r, w = os.pipe()
        os.set_blocking(w, False)
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except (ValueError, OSError):  # not the main thread
        return

    def watch():
        while True:
            try:
                data = os.read(r, 64)
            except OSError:
                return
            for signum in data:
                if signum in TERMINATING:
                    _seen_while_deferring(signum)

    threading.Thread(target=watch, name="watch signals", daemon=True).start()


def os_error_line(exc, written=(), display=None):
    """An OSError as one line: ``cannot write PATH: REASON`` when PATH is one of the ``written``
    paths (the outputs), inside or a parent folder of one, else ``PATH: REASON``. A temporary
    file of an atomic write (``.NAME.tmpPID``) is named by the file it was to become; an error
    without a file name (a full disk on write) names the first output. ``display(path)``: the path as shown
    (e.g. without an application's staging folder)."""
    import re
    from pathlib import Path

    reason = exc.strerror or str(exc)
    name = exc.filename if exc.filename is not None else exc.filename2
    if name is None:
        return f"cannot write {written[0]}: {reason}" if written else reason
    path = Path(os.fsdecode(name))
    m = re.fullmatch(r"\.(.+)\.tmp\d+", path.name)
    if m:
        path = path.with_name(m.group(1))
    if display is not None:
        path = Path(display(path))
    try:
        full = path.resolve()
        outs = [Path(w).resolve() for w in written]
        inside = any(full.is_relative_to(w) or w.is_relative_to(full) for w in outs)  # or a parent
    except (OSError, RuntimeError):
        inside = False
    return f"cannot write {path}: {reason}" if inside or m else f"{path}: {reason}"


PROGRESS_AFTER = 2.0  # seconds: no progress lines (not on a terminal) for shorter runs
REDRAW_AFTER = 0.5  # seconds: a terminal's bar is redrawn at least this often while called
LINE_EVERY = 60.0  # seconds: not on a terminal, a run that crawls still gets a line this often


class Progress:
    """Progress on stderr. On a terminal a bar, redrawn when the percentage changes and, while
    it is called, at least every ``REDRAW_AFTER`` seconds (a run that crawls still moves):
    ``case1 [######   ] 24%  t = 2.4/10  3,120 steps/s  ~12 s left`` (the time and the time
    left at the pace so far with ``unit="time"``; the rate when the caller passes ``steps``,
    the steps done so far); else (a log, a pipe) a plain
    line at every 10 % once the work has gone on for ``lines_after`` seconds, e.g.
    ``case1: t = 1/10 (10 %)`` (``unit="time"``, for ``show(t, stop)``) or
    ``setpoint: 40/400 runs (10 %)`` (``unit="runs"``, for ``progress(done, total)``), and
    between them, for work that crawls, a line at least every ``LINE_EVERY`` seconds while
    called, with the rate and the time left: ``case1: t = 0.0083/10 (0 %)  1,839 steps/s  ~13 h left``."""

    def __init__(self, label, unit="time", *, bar_after=0.0, lines_after=PROGRESS_AFTER):
        self.label, self.unit = label, unit
        self.bar_after, self.lines_after = bar_after, lines_after
        self.start = None
        self.first_steps = None
        self.first_done = None
        self.last_pct = -1
        self.last_draw = None
        self.width = 0
        self.last_decile = 0
        self.last_line = None

    def __call__(self, done, total, steps=None):
        import time

        now = time.monotonic()
        if self.start is None:
            self.start, self.first_steps, self.first_done = now, steps, done
        frac = min(1.0, max(0.0, done / total)) if total else 1.0
        pct = int(100 * frac + 1e-9)
        stream = sys.stderr
        try:
            tty = stream.isatty()
        except (AttributeError, ValueError):
            tty = False
        if tty:
            due = self.last_draw is None or now - self.last_draw >= REDRAW_AFTER
            if (pct != self.last_pct or due) and now - self.start >= self.bar_after:
                self.last_pct, self.last_draw = pct, now
                text = self._bar(pct, done, total, steps, now)
                self.width = max(self.width, len(text))
                stream.write("\r" + text.ljust(self.width))
                _BarLine.stream = stream
                if pct >= 100:
                    _BarLine.end()
                stream.flush()
            return
        decile = pct // 10
        crawling = now - (self.start if self.last_line is None else self.last_line) >= LINE_EVERY
        if (decile > self.last_decile or crawling) and now - self.start >= self.lines_after:
            what = f"{done}/{total} runs" if self.unit == "runs" else f"t = {done:.6g}/{total:.6g}"
            pace = self._pace(pct, done, total, steps, now) if decile <= self.last_decile else ""
            stream.write(f"{self.label}: {what} ({pct} %){pace}\n")
            stream.flush()
            self.last_line = now
        self.last_decile = max(self.last_decile, decile)

    def _bar(self, pct, done, total, steps, now):
        text = f"{self.label:>14} [{'#' * (pct // 4):<25}] {pct:3d}%"
        if self.unit == "time":
            text += f"  t = {done:.6g}/{total:.6g}"
        return text + self._pace(pct, done, total, steps, now)

    def _pace(self, pct, done, total, steps, now):
        """``  1,839 steps/s  ~13 h left``: the rate (when the caller passes ``steps``) and
        the time left at the pace so far (``unit="time"``)."""
        text = ""
        elapsed = now - self.start
        if steps is not None and self.first_steps is not None and elapsed > 0:
            rate = (steps - self.first_steps) / elapsed
            text += f"  {rate:,.0f} steps/s" if rate >= 100 else f"  {rate:.3g} steps/s"
        if self.unit == "time" and pct < 100 and elapsed > 0 and done > self.first_done:
            text += f"  ~{_duration((total - done) * elapsed / (done - self.first_done))} left"
        return text


def _duration(seconds):
    """A rough duration: ``40 s``, ``12 min``, ``8.5 h``, ``3.2 days``."""
    if seconds < 100:
        return f"{seconds:.0f} s"
    if seconds < 6000:
        return f"{seconds / 60:.0f} min"
    if seconds < 360000:
        return f"{seconds / 3600:.2g} h"
    return f"{seconds / 86400:.2g} days"


def unexpected(name, exc, verbose):
    """An exception nobody expected (a bug) as one line, the traceback with ``verbose``;
    returns the exit status 1."""
    if verbose:
        import traceback

        traceback.print_exception(exc)
    say(
        f"{name}: failed: unexpected {type(exc).__name__}: {exc}"
        + ("" if verbose else " (--verbose shows the traceback)")
    )
    return EXIT_FAILURE


def command_main(argv, name, prepare, run, interrupted_text=lambda: "interrupted"):
    """Run a command line: ``args = prepare(argv)``, then ``run(args)``; returns the exit
    status. ``argv=None``: the process's own arguments, and being the program, a Ctrl-C during
    the interpreter's shutdown ends it at once. While the arguments are parsed and the modules
    imported a Ctrl-C is noted and acted on right after (see :func:`defer_interrupts`): any
    Ctrl-C is one line (``name: interrupted_text()``) and exit status 130; SIGTERM and SIGHUP
    are Ctrl-C too (``interrupted by SIGTERM``), with exit status 128 + the signal (143, 129);
    a second signal ends the process at once (:func:`abort`)."""
    command = argv is None
    line = f"{name}: interrupted"
    _received.clear()
    _abort["acted"] = _said["interrupted"] = False
    resume = defer_interrupts(line, command)
    if command:
        _abort["line"] = line
        watch_signals(name)
    try:
        try:
            with safe_streams():
                try:
                    try:
                        args = prepare(argv)
                    finally:
                        if resume():
                            raise KeyboardInterrupt
                    return run(args)
                except SystemExit as exc:  # --help, --version, usage errors
                    return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
                except KeyboardInterrupt:
                    return interrupted(f"{name}: {interrupted_text()}", command)
        except KeyboardInterrupt:
            return interrupted(line, command)
    finally:
        resume()
        if command:
            exit_silently_on_interrupt(line)
