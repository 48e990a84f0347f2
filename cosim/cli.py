"""``python -m cosim``: the generic master's command line, in fmpy's style.

    python -m cosim simulate SYSTEM [--stop-time T] [--step-size H] [--method M]
                             [--start-values comp.var=VALUE ...] [--record comp.var ...]
                             [--output-file F.csv] [--output-interval DT] [--variable-step]
    python -m cosim info SYSTEM        # components, connections, schedule, loops, warnings
    python -m cosim validate SYSTEM    # read and check everything, instantiate nothing
    python -m cosim --version

SYSTEM is an ``.ssp`` archive, an ``.ssd`` file, or one ``.fmu`` (run alone). The global
options ``--quiet``/``--verbose`` may come before or after the command. Exit status: 0 done
(also when an FMU ended the run itself: status "terminated"), 1 a failing FMU or a file that
cannot be written, 2 a bad system description or option, 130 interrupted.

The helpers below (version, one-line argparse errors, output that survives a closed pipe,
progress on a terminal and in logs) are shared with ``cstr-cosim`` (``cstr_cosim.cli``).
"""
import contextlib
import os
import sys

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPT = 0, 1, 2, 130
NAME = "cosim"
DISTRIBUTION = "cstr-cosim"            # the distribution that installs the import name cosim


# --- what users read: shared with cstr_cosim.cli --------------------------------------------

def package_version(distribution=DISTRIBUTION):
    """The installed version of ``distribution``; in a source tree that is not installed,
    the version in its pyproject.toml, marked so."""
    from importlib import metadata
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        pass
    try:
        import tomllib
        from pathlib import Path
        project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml")
                                .read_text("utf-8"))["project"]
        if project["name"] == distribution:
            return f"{project['version']} (source tree, not installed)"
    except (OSError, ValueError, KeyError, TypeError):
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
    group.add_argument("-q", "--quiet", action="store_true", default=off,
                       help="no progress and no chatter: only errors and the results")
    group.add_argument("-v", "--verbose", action="store_true", default=off,
                       help="more detail: progress from the start, warnings, full tracebacks "
                            "of unexpected errors")
    parser.add_argument("--version", action="version", version=f"{prog} {version}",
                        help="print the version and exit")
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
        except (OSError, ValueError, AttributeError):   # not a file descriptor (e.g. captured)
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


def interrupted(line, command):
    """After Ctrl-C: say ``line`` (once); for a command (not main([...]) in-process) a further
    Ctrl-C, also during the interpreter's shutdown, ends the process at once."""
    if command:
        exit_silently_on_interrupt(line)
    if not _said["interrupted"]:
        _said["interrupted"] = True
        say(line)
    return EXIT_INTERRUPT


def _sigint_handler(handler):
    """Install ``handler`` for SIGINT unless Ctrl-C is ignored (a background job) or this is
    not the main thread; returns the previous handler, or None when nothing was installed."""
    import signal
    try:
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
            return None
        return signal.signal(signal.SIGINT, handler)
    except (ValueError, OSError, TypeError):
        return None


def exit_silently_on_interrupt(line=None):
    """Ctrl-C from now on: write ``line`` (unless said already) and end the process with
    status 130, without the interpreter's shutdown (whose joins and atexit handlers would
    print tracebacks when interrupted)."""
    def now(signum=None, frame=None):
        if line and not _said["interrupted"]:
            _said["interrupted"] = True
            try:
                os.write(2, f"\n{line}\n".encode())
            except OSError:
                pass
        os._exit(EXIT_INTERRUPT)
    _sigint_handler(now)
    return now


def defer_interrupts(line):
    """Note a Ctrl-C instead of raising it (a second one ends the process, saying ``line``)
    until the returned ``resume()`` is called: it restores the previous handler and tells
    whether Ctrl-C was pressed meanwhile (later calls: False). For argument parsing and
    imports: an import cut by KeyboardInterrupt can leave a C extension half-initialised,
    whose later errors no longer look like Ctrl-C."""
    import signal
    from . import startup
    noted = []

    def note(signum, frame):
        if noted:
            exit_silently_on_interrupt(line)()
        noted.append(signum)
    previous = [_sigint_handler(note)]
    if startup.EARLY is not None and previous[0] is startup.EARLY[0]:
        # started by `python -m` (cosim.startup): take over its Ctrl-C, and restore the
        # interpreter's own handler in the end, not the early one
        handler, pressed = startup.EARLY
        startup.EARLY = None
        previous[0] = signal.default_int_handler
        noted.extend(pressed)

    def resume():
        handler, previous[0] = previous[0], None
        if handler is not None:
            try:
                signal.signal(signal.SIGINT, handler)
            except (ValueError, OSError, TypeError):
                pass
        pressed = bool(noted)
        noted.clear()
        return pressed
    return resume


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
        inside = any(full.is_relative_to(w) or w.is_relative_to(full) for w in outs)   # or a parent
    except (OSError, RuntimeError):
        inside = False
    return f"cannot write {path}: {reason}" if inside or m else f"{path}: {reason}"


PROGRESS_AFTER = 2.0        # seconds: no progress lines (not on a terminal) for shorter runs


class Progress:
    """Progress on stderr. On a terminal a bar, redrawn when the percentage changes; else
    (a log, a pipe) a plain line at every 10 % - never more often - once the work has gone
    on for ``lines_after`` seconds, e.g. ``case1: t = 1/10 (10 %)`` (``unit="time"``, for
    ``show(t, stop)``) or ``setpoint: 40/400 runs (10 %)`` (``unit="runs"``, for
    ``progress(done, total)``)."""

    def __init__(self, label, unit="time", *, bar_after=0.0, lines_after=PROGRESS_AFTER):
        self.label, self.unit = label, unit
        self.bar_after, self.lines_after = bar_after, lines_after
        self.start = None
        self.last_pct = -1
        self.last_decile = 0

    def __call__(self, done, total):
        import time
        now = time.monotonic()
        if self.start is None:
            self.start = now
        frac = min(1.0, max(0.0, done / total)) if total else 1.0
        pct = int(100 * frac + 1e-9)
        stream = sys.stderr
        try:
            tty = stream.isatty()
        except (AttributeError, ValueError):
            tty = False
        if tty:
            if pct != self.last_pct and now - self.start >= self.bar_after:
                self.last_pct = pct
                stream.write(f"\r{self.label:>14} [{'#' * (pct // 4):<25}] {pct:3d}%")
                _BarLine.stream = stream
                if pct >= 100:
                    _BarLine.end()
                stream.flush()
            return
        decile = pct // 10
        if decile > self.last_decile:
            self.last_decile = decile
            if now - self.start >= self.lines_after:
                what = (f"{done}/{total} runs" if self.unit == "runs"
                        else f"t = {done:.6g}/{total:.6g}")
                stream.write(f"{self.label}: {what} ({pct} %)\n")
                stream.flush()


# --- python -m cosim ------------------------------------------------------------------------

def _value(text):
    """A start value from the command line: a number, true/false, or the text itself."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def _start_values(items):
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or "." not in name:
            raise SystemExit(_usage(f"--start-values {item!r}: expected comp.var=VALUE"))
        out[name.strip()] = _value(value.strip())
    return out


def _usage(message):
    say(f"{NAME}: error: {message}")
    return EXIT_USAGE


def _load(path):
    from pathlib import Path
    from .ssp import load_system
    from .system import Component, System
    p = Path(path)
    if p.suffix.lower() == ".fmu":
        return System([Component(p.stem, p)], name=p.stem)
    return load_system(p)


def _progress(args):
    if args.quiet:
        return None
    return Progress(NAME, "time", bar_after=0.0 if args.verbose else PROGRESS_AFTER,
                    lines_after=0.0 if args.verbose else PROGRESS_AFTER)


def _input_table(path):
    if path is None:
        return None
    from .inputs import read_input_file
    return read_input_file(path)


def cmd_simulate(args):
    from .master import simulate
    system = _load(args.system)
    try:
        res = simulate(system, start_time=args.start_time, stop_time=args.stop_time,
                       step_size=args.step_size, method=args.method,
                       parameters=_start_values(args.start_values), record=args.record or (),
                       output_interval=args.output_interval, output_file=args.output_file,
                       variable_step=args.variable_step, progress=_progress(args),
                       input=_input_table(args.input_file), rtol=args.rtol, atol=args.atol,
                       min_step=args.min_step, max_step=args.max_step)
    finally:
        system.close()
    print(f"{res.status}: {res.message}")
    if args.output_file:
        print(f"wrote {args.output_file}")
    return EXIT_OK


def cmd_info(args):
    from . import schedule
    from .system import check
    system = _load(args.system)
    try:
        resolved = check(system, need_step=False)
        print(f"system {system.name}" + (f" ({system.source})" if system.source else ""))
        print(f"experiment: start {resolved.start_time!r}, stop {resolved.stop_time!r}, "
              f"step {resolved.step_size!r}")
        print("components:")
        for name, rc in resolved.components.items():
            md = rc.model_description
            print(f"  {name:24} {rc.fmu.name} (FMI {md.fmiVersion}, {md.generationTool or 'unknown tool'})")
        print("connections:")
        for a, b in resolved.connections:
            op = resolved.transforms.get((b.component, b.name))
            extra = "" if op is None else (f"  [y = {op[1]!r}*x + {op[2]!r}]" if op[0] == "linear"
                                           else f"  [mapping {op[1]}]")
            print(f"  {a.path} -> {b.path} ({a.type}){extra}")
        print("schedule (Gauss-Seidel):")
        for op in schedule.gauss_seidel_plan(resolved):
            print(f"  {op}")
        loops = schedule.algebraic_loops(resolved)
        print("algebraic loops: " + ("; ".join(" -> ".join(l) for l in loops) if loops else "none"))
        for w in resolved.warnings:
            print(f"warning: {w}")
    finally:
        system.close()
    return EXIT_OK


def cmd_validate(args):
    from .system import check
    system = _load(args.system)
    try:
        resolved = check(system, need_step=False)
    finally:
        system.close()
    for w in resolved.warnings:
        print(f"warning: {w}")
    print(f"valid: {len(resolved.components)} components, {len(resolved.connections)} connections"
          + (f", {len(resolved.warnings)} warnings" if resolved.warnings else ""))
    return EXIT_OK


DESCRIPTION = """\
Co-simulate FMI 2.0 co-simulation FMUs: a system of them described by an SSP archive or an
SSD file (components, connections with their linear transformations, parameters), or a
single FMU. The master steps with a fixed communication step (Gauss-Seidel or Jacobi) or
with step-doubling error control, and writes the connected outputs as fmpy's CSV."""

EPILOG = """\
SYSTEM: an .ssp archive, an .ssd file, or one .fmu (run alone).
The global options --quiet, --verbose may come before or after the command.

output: results and listings on stdout (simulate: its status line; with --output-file the
CSV goes to that file); progress, warnings and errors on stderr. Progress: for runs longer
than 2 s a bar on a terminal, else a line every 10 %; none with --quiet. Output to a closed
pipe (e.g. | head) is dropped; the command still completes.

exit status:
  0    done (also when an FMU ended the run itself: status "terminated")
  1    a failing FMU, or a file that cannot be written
  2    a bad system description or option (one line)
  130  interrupted (Ctrl-C)"""


def build_parser():
    import argparse
    version = package_version()
    Parser = parser_class(NAME)
    common = Parser(add_help=False)
    add_global_options(common, sub=True, prog="python -m cosim", version=version)
    parser = Parser(prog="python -m cosim", description=DESCRIPTION, epilog=EPILOG,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    add_global_options(parser, sub=False, prog="python -m cosim", version=version)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, help, description):
        return sub.add_parser(name, help=help, description=description, parents=[common])
    p = command("simulate", "co-simulate a system and print its status (CSV with --output-file)",
                "Co-simulate SYSTEM from its start to its stop time and print the final status "
                "('complete', or 'terminated' when an FMU ended the run); with --output-file "
                "write the connected outputs (and --record) as CSV.")
    p.add_argument("system", help=".ssp, .ssd or .fmu")
    p.add_argument("--start-time", type=float, default=None, help="default: the system's")
    p.add_argument("--stop-time", type=float, default=None, help="default: the system's")
    p.add_argument("--step-size", type=float, default=None, help="communication step (default: the system's)")
    p.add_argument("--method", default="gauss-seidel", choices=("gauss-seidel", "jacobi"))
    p.add_argument("--start-values", nargs="+", metavar="comp.var=VALUE", help="start values")
    p.add_argument("--record", nargs="+", metavar="comp.var", help="variables to record beside the connected outputs")
    p.add_argument("--output-file", default=None, metavar="F.csv", help="write the results here (CSV)")
    p.add_argument("--output-interval", type=float, default=None, help="rows every DT (default: every step)")
    p.add_argument("--variable-step", action="store_true", help="step-doubling error control")
    p.add_argument("--rtol", type=float, default=None, help="variable step: relative tolerance (default 0.03)")
    p.add_argument("--atol", type=float, default=None, help="variable step: absolute tolerance (default 0.03)")
    p.add_argument("--min-step", type=float, default=None,
                   help="variable step: smallest step (default: the step size without --rtol/--atol)")
    p.add_argument("--max-step", type=float, default=None, help="variable step: largest step")
    p.add_argument("--input-file", default=None, metavar="F.csv",
                   help="input signals (fmpy's CSV: a header with time and comp.var names)")
    p.set_defaults(func=cmd_simulate)
    p = command("info", "components, connections, schedule, algebraic loops, warnings",
                "Read and check SYSTEM and print its components, connections (with their "
                "transformations), the Gauss-Seidel schedule, algebraic loops and warnings.")
    p.add_argument("system", help=".ssp, .ssd or .fmu")
    p.set_defaults(func=cmd_info)
    p = command("validate", "read and check a system without running it",
                "Read and check everything of SYSTEM, instantiate nothing; print the warnings "
                "and a one-line verdict.")
    p.add_argument("system", help=".ssp, .ssd or .fmu")
    p.set_defaults(func=cmd_validate)
    return parser


def _prepare(argv):
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet and args.verbose:
        parser.error("--quiet and --verbose exclude each other")
    from . import master, schedule, ssp, system   # noqa: F401  (imported while Ctrl-C is deferred)
    return args


def _run(args):
    import warnings
    from .errors import CosimError, SystemDescriptionError
    try:
        with warnings.catch_warnings():
            if not args.verbose:
                warnings.simplefilter("ignore")      # listed by info/validate instead
            return args.func(args)
    except SystemDescriptionError as exc:
        say(f"{NAME}: error: {exc}")
        return EXIT_USAGE
    except CosimError as exc:
        say(f"{NAME}: failed: {exc if args.verbose else str(exc).splitlines()[0]}")
        return EXIT_FAILURE
    except OSError as exc:
        out = getattr(args, "output_file", None)
        say(f"{NAME}: failed: {os_error_line(exc, [out] if out else [])}")
        return EXIT_FAILURE
    except Exception as exc:                        # a bug: one line, the traceback with --verbose
        return unexpected(NAME, exc, args.verbose)


def unexpected(name, exc, verbose):
    """An exception nobody expected (a bug) as one line, the traceback with ``verbose``;
    returns the exit status 1."""
    if verbose:
        import traceback
        traceback.print_exception(exc)
    say(f"{name}: failed: unexpected {type(exc).__name__}: {exc}"
        + ("" if verbose else " (--verbose shows the traceback)"))
    return EXIT_FAILURE


def main(argv=None):
    """The command line; returns the exit status (see :func:`command_main`)."""
    return command_main(argv, NAME, _prepare, _run)


def command_main(argv, name, prepare, run, interrupted_text=lambda: "interrupted"):
    """Run a command line: ``args = prepare(argv)``, then ``run(args)``; returns the exit
    status. ``argv=None``: the process's own arguments, and being the program, a Ctrl-C during
    the interpreter's shutdown ends it at once. While the arguments are parsed and the modules
    imported a Ctrl-C is noted and acted on right after (see :func:`defer_interrupts`): any
    Ctrl-C is one line (``name: interrupted_text()``) and exit status 130."""
    command = argv is None
    line = f"{name}: interrupted"
    resume = defer_interrupts(line)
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
                except SystemExit as exc:           # --help, --version, usage errors
                    return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
                except KeyboardInterrupt:
                    return interrupted(f"{name}: {interrupted_text()}", command)
        except KeyboardInterrupt:
            return interrupted(line, command)
    finally:
        resume()
        if command:
            exit_silently_on_interrupt(line)
