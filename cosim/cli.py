"""``python -m cosim``: the generic master's command line, in fmpy's style.

    python -m cosim simulate SYSTEM [--stop-time T] [--step-size H] [--method M]
                             [--start-values NAME=VALUE ...] [--record NAME ...]
                             [--output-file F.csv] [--output-interval DT] [--variable-step]
    python -m cosim info SYSTEM        # components, parameters, connections, schedule, loops,
                                       # warnings; one FMU: default experiment, variables
    python -m cosim validate SYSTEM    # read and check everything, instantiate nothing
    python -m cosim --version

SYSTEM is an ``.ssp`` archive, an ``.ssd`` file, or one ``.fmu`` (run alone as fmpy runs it:
:mod:`cosim.single_fmu`; NAME is then the FMU's own name, ``h``, else ``comp.var``). The
global options ``--quiet``/``--verbose`` may come before or after the command. Exit status:
0 done (also when an FMU ended the run itself: status "terminated"), 1 a failing FMU or a
file that fails while written, 2 a bad system description, option or output file (refused
before the run), 130 interrupted (with --output-file the rows so far in
``NAME.incomplete.csv``). Messages of the Python API name the options (:func:`cli_words`).

The console (exit statuses, Ctrl-C, progress, one-line errors) is :mod:`cosim.console`.
"""

from .console import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_USAGE,
    PROGRESS_AFTER,
    Progress,
    add_global_options,
    command_main,
    last_words,
    os_error_line,
    package_version,
    parser_class,
    say,
    unexpected,
)

NAME = "cosim"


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
        if not sep or not name.strip():
            raise SystemExit(
                _usage(
                    f"--start-values {item}: expected NAME=VALUE (comp.var=VALUE in a system, var=VALUE for one FMU)"
                )
            )
        out[name.strip()] = _value(value.strip())
    return out


def _usage(message):
    say(f"{NAME}: error: {message}")
    return EXIT_USAGE


# The Python API's keywords, as the command line's options (messages of SystemDescriptionError)
OPTION_OF = {
    "start_time": "--start-time",
    "stop_time": "--stop-time",
    "step_size": "--step-size",
    "output_interval": "--output-interval",
    "variable_step": "--variable-step",
    "rtol": "--rtol",
    "atol": "--atol",
    "min_step": "--min-step",
    "max_step": "--max-step",
    "method=": "--method",
    "parameters=": "--start-values",
    "record=": "--record",
    "max_entry_bytes": "--max-entry-bytes",
    "max_extract_bytes": "--max-extract-bytes",
    "max_entries": "--max-entries",
    "output_file=": "--output-file",
}
# what a check says about a value it was given, and the option that gave it
_GIVEN = (("start time", "start_time"), ("stop time", "stop_time"), ("step size", "step_size"))


def cli_words(message, args=None):
    """A message of the Python API in the command line's words: ``step_size=`` and
    ``step_size`` are ``--step-size``, ``parameter 'x'`` (a start value given by the caller)
    is ``--start-values x``, ``recorded variable 'x'`` is ``--record x``; "step size 0.0" is
    "--step-size 0.0" when that option gave it. ``max_memory=`` has no option."""
    import re

    text = re.sub(r"\bparameter '([^']+)'", r"--start-values \1", message)
    text = re.sub(r"\brecorded variable '([^']+)'", r"--record \1", text)
    text = text.replace(", or max_memory=", "").replace("max_memory=", "max_memory (Python API)")
    text = re.sub(
        r"(?<![-\w])(" + "|".join(k.rstrip("=") for k in OPTION_OF) + r")\b(=?)",
        lambda m: OPTION_OF.get(m.group(1) + m.group(2)) or OPTION_OF.get(m.group(1)) or m.group(0),
        text,
    )
    for words, key in _GIVEN:
        if args is not None and getattr(args, key, None) is not None:
            text = re.sub(rf"\b{words} (?=[-+\d.]|inf|nan)", OPTION_OF[key] + " ", text)
    return text


def collapsed(lines):
    """Lines in their first order, each once; one seen n > 1 times ends with ``(n times)``."""
    counts = {}
    for line in lines:
        counts[line] = counts.get(line, 0) + 1
    return [line if n == 1 else f"{line} ({n} times)" for line, n in counts.items()]


def _refuse(what, problem, valid=""):
    from .errors import SystemDescriptionError

    raise SystemDescriptionError(what, problem, valid)


def _load(args):
    from pathlib import Path
    from .ssp import load_system

    _check_system_path(args.system)
    return load_system(
        Path(args.system),
        max_entry_bytes=args.max_entry_bytes,
        max_extract_bytes=args.max_extract_bytes,
        max_entries=args.max_entries,
    )


_SIZE_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def _size(text):
    """A byte count from the command line: an integer >= 1, with an optional K, M, G or T
    (KiB, MiB, GiB, TiB): ``256M``."""
    import argparse
    import re

    m = re.fullmatch(r"\s*(\d+)\s*([KMGT]?)(?:i?B)?\s*", text, re.IGNORECASE)
    if not m or int(m.group(1)) < 1:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a size: an integer >= 1 with an optional K, M, G or T (e.g. 512M)"
        )
    return int(m.group(1)) * _SIZE_UNITS[m.group(2).upper()]


def _positive_int(text):
    import argparse

    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= 1")
    return n


def check_output_file(path, option="--output-file"):
    """Refuse, before any run, an output file that cannot be written (the rule of the Python
    API too: :func:`cosim.arguments.check_output_path`)."""
    from .arguments import check_output_path

    check_output_path(path, f"{option} {path}")


def _progress(args):
    if args.quiet:
        return None
    return Progress(
        NAME,
        "time",
        bar_after=0.0 if args.verbose else PROGRESS_AFTER,
        lines_after=0.0 if args.verbose else PROGRESS_AFTER,
    )


_INTERRUPTED = {"text": None}  # what the interrupted line says beyond "interrupted"


def _incomplete_name(path):
    from .master import incomplete_path

    return incomplete_path(path)


def _kept(output_file):
    """The last words of a run ended at once (:func:`cosim.console.last_words`): where its rows are."""
    if output_file and _incomplete_name(output_file).is_file():
        return f"the rows so far in {_incomplete_name(output_file)}"
    return None


def _check_system_path(path):
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        extracted = (p / "modelDescription.xml").is_file()
        _refuse(
            f"SYSTEM {path}",
            "is a folder, not a file" + (" (an extracted FMU)" if extracted else ""),
            "an .ssp archive, an .ssd file or an .fmu",
        )
    if not p.exists():
        _refuse(f"SYSTEM {path}", "does not exist", "an .ssp archive, an .ssd file or an .fmu")
    if p.suffix.lower() not in (".ssp", ".ssd", ".fmu"):
        _refuse(f"SYSTEM {path}", "is neither an .ssp, an .ssd nor an .fmu file")


def _input_table(path):
    if path is None:
        return None
    from .inputs import read_input_file

    return read_input_file(path)


def cmd_simulate(args):
    from .master import simulate

    _check_system_path(args.system)
    if args.output_file:
        check_output_file(args.output_file)
    parameters = _start_values(args.start_values)
    system = _load(args)
    try:
        with last_words(lambda: _kept(args.output_file)):
            res = _simulate(simulate, system, parameters, args)
    except KeyboardInterrupt as exc:
        text = str(exc) or "interrupted"  # "interrupted at t = ..." from the loop
        partial = getattr(exc, "result", None)
        if args.output_file and partial is not None:
            rows = partial.values
            kept = f"the rows up to t = {float(rows['time'][-1])!r}" if len(rows) else "no rows"
            text += f"; {kept} in {_incomplete_name(args.output_file)}"
        _INTERRUPTED["text"] = text
        raise
    finally:
        system.close()
    print(f"{res.status}: {res.message}")
    if args.output_file:
        print(f"wrote {args.output_file}")
    return EXIT_OK


def _simulate(simulate, system, parameters, args):
    from .settings import RunSettings
    from pathlib import Path

    from .model_exchange import wants_model_exchange

    run = RunSettings(
        start_time=args.start_time,
        stop_time=args.stop_time,
        step_size=args.step_size,
        parameters=parameters,
        output_interval=args.output_interval,
        record=args.record or (),
        input=_input_table(args.input_file),
        event_mode=not args.no_event_mode,
        early_return=not args.no_early_return,
        me_rtol=args.me_rtol,
        me_atol=args.me_atol,
        isolation=args.isolation,
        call_timeout=args.call_timeout,
        workers=args.workers,
        worker_kind=args.worker_kind,
    )
    if str(args.system).lower().endswith(".fmu") and wants_model_exchange(Path(args.system), args.fmi_type):
        return _simulate_me(simulate, run, args)
    extra = {"fmi_type": args.fmi_type} if args.fmi_type is not None else {}
    return simulate(
        system, run=run, algorithm=_algorithm(args), output_file=args.output_file, progress=_progress(args), **extra
    )


def _simulate_me(simulate, run, args):
    """A single FMU as Model Exchange (asked for, or it has only ME): --rtol/--atol are the ME
    solver's, with --variable-step the step control's (as for co-simulation)."""
    tolerances = {k: getattr(args, k) for k in ("rtol", "atol") if getattr(args, k) is not None}
    if args.variable_step:
        tolerances = {}  # (in the algorithm)
    return simulate(
        args.system,
        run=run,
        algorithm=_algorithm(args) if args.variable_step else None,
        output_file=args.output_file,
        progress=_progress(args),
        fmi_type="ModelExchange",
        **tolerances,
    )


def _algorithm(args):
    """The options' algorithm: a FixedStep, or with --variable-step a VariableStep (its options
    without --variable-step would not be applied: refused by name, as simulate() does)."""
    from .settings import FixedStep, VariableStep

    if not args.variable_step:
        given = [o for o in ("rtol", "atol", "min_step", "max_step") if getattr(args, o) is not None]
        if given or args.at_min_step != "warn":
            from .errors import SystemDescriptionError

            name = "--" + (given[0] if given else "at_min_step").replace("_", "-")
            raise SystemDescriptionError(
                name,
                "is a setting of the variable-step mode: without --variable-step it would not be applied",
                "--variable-step, or leave it out",
            )
    variable = VariableStep(
        method=args.method,
        rtol=args.rtol,
        atol=args.atol,
        min_step=args.min_step,
        max_step=args.max_step,
        at_min_step=args.at_min_step,
    )
    return variable if args.variable_step else FixedStep(method=args.method)


def _num(x):
    """A number as the CSV writes it (shortest round trip), or "not set"."""
    if x is None:
        return "not set"
    return repr(float(x)) if isinstance(x, float) else str(x)


def _table(rows, indent="  "):
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    return [indent + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


def _variable_rows(variables):
    rows = [("name", "type", "causality", "variability", "start", "unit", "description")]
    rows += [
        (
            v.name,
            v.type,
            v.causality,
            v.variability,
            v.start if v.start is not None else "-",
            v.unit or "-",
            v.description or "",
        )
        for v in variables
    ]
    return _table(rows)


def _fmu_kind(md):
    kinds = [
        k
        for k, attr in (
            ("co-simulation", "coSimulation"),
            ("model exchange", "modelExchange"),
            ("scheduled execution", "scheduledExecution"),
        )
        if getattr(md, attr, None) is not None
    ]
    return ", ".join(kinds) or "no interface"


def _info_single(system, resolved):
    from .single_fmu import SingleFMU

    single: SingleFMU = system.single
    rc = resolved.components[single.component]
    md = rc.model_description
    e = single.experiment
    print(f"FMU {single.fmu.name} (FMI {md.fmiVersion} {_fmu_kind(md)}, {md.generationTool or 'unknown tool'})")
    if md.description:
        print(f"  {md.description}")

    def origin(declared, default):
        return "" if declared is not None else f" ({default})"

    print(
        f"default experiment: start {_num(resolved.start_time)}{origin(e.start_time, 'not declared: 0')}, "
        f"stop {_num(resolved.stop_time)}{origin(e.stop_time, 'not declared: start + 1')}, "
        f"step {_num(resolved.step_size)} ({single.step_origin()}), "
        f"tolerance {_num(e.tolerance) if e.tolerance is not None else 'not declared'}"
    )
    print("recorded by default: " + (", ".join(single.outputs) or "nothing"))
    print(f"variables ({len(single.variables)}):")
    for line in _variable_rows(single.variables):
        print(line)


def _parameter_lines(resolved):
    """``comp.var = value`` of every parameter: the value the system sets, else the FMU's start."""
    rows = [("parameter", "value", "from", "unit")]
    for name, rc in resolved.components.items():
        assigned = {var.name: value for var, value in rc.start_values}
        for v in rc.model_description.modelVariables:
            if v.causality != "parameter":
                continue
            from .system import variable_unit

            if v.name in assigned:
                value, origin = assigned[v.name], "system"
            else:
                value, origin = v.start, "FMU start"
            text = "-" if value is None else (repr(value) if isinstance(value, float) else str(value))
            rows.append((f"{name}.{v.name}", text, origin, variable_unit(v) or "-"))
    return _table(rows) if len(rows) > 1 else ["  none"]


def _transform_text(op):
    from .system import ResolvedLinear

    if isinstance(op, ResolvedLinear):
        return f"  [y = {_num(op.factor)}*x + {_num(op.offset)}]"
    return "  [mapping " + ", ".join(f"{_num(a)} -> {_num(b)}" for a, b in op.table.items()) + "]"


def _schedule_text(op):
    """A step of the schedule in words: ``get a.x, a.y``, ``set b.u <- a.x``, ``loop ...``."""
    from . import schedule

    if isinstance(op, schedule.Get):
        return "get " + ", ".join(f"{op.component}.{o}" for o in op.outputs)
    if isinstance(op, schedule.Set):
        return "set " + ", ".join(f"{op.component}.{i} <- {c}.{o}" for i, (c, o) in op.inputs)
    if isinstance(op, schedule.Loop):
        return "iterate the loop " + " -> ".join(f"{c}.{o}" for c, o in op.nodes)
    return str(op)


def cmd_info(args):
    from . import schedule
    from .system import check

    system = _load(args)
    try:
        resolved = check(system, need_step=False)
        if system.single is not None:
            _info_single(system, resolved)
        else:
            print(f"system {system.name}" + (f" ({system.source})" if system.source else ""))
            print(
                f"experiment: start {_num(resolved.start_time)}, stop {_num(resolved.stop_time)}, "
                f"step {_num(resolved.step_size)}"
            )
            print("components:")
            for name, rc in resolved.components.items():
                md = rc.model_description
                print(f"  {name:24} {rc.fmu.name} (FMI {md.fmiVersion}, {md.generationTool or 'unknown tool'})")
            print("parameters:")
            for line in _parameter_lines(resolved):
                print(line)
            print("connections:")
            for a, b in resolved.connections:
                op = resolved.transforms.get((b.component, b.name))
                print(f"  {a.path} -> {b.path} ({a.type})" + ("" if op is None else _transform_text(op)))
            print("schedule (Gauss-Seidel):")
            for op in schedule.gauss_seidel_plan(resolved):
                print(f"  {_schedule_text(op)}")
            loops = schedule.algebraic_loops(resolved)
            print("algebraic loops: " + ("; ".join(" -> ".join(loop) for loop in loops) if loops else "none"))
        for w in collapsed(resolved.warnings):
            print(f"warning: {w}")
    finally:
        system.close()
    return EXIT_OK


def cmd_validate(args):
    from .system import check

    system = _load(args)
    try:
        resolved = check(system, need_step=False)
    finally:
        system.close()
    for w in collapsed(resolved.warnings):
        print(f"warning: {w}")
    notes = f", {len(resolved.warnings)} warnings" if resolved.warnings else ""
    if system.single is not None:
        md = resolved.components[system.single.component].model_description
        print(
            f"valid: {system.single.fmu.name} (FMI {md.fmiVersion} {_fmu_kind(md)}), "
            f"{len(system.single.variables)} variables, from {_num(resolved.start_time)} to "
            f"{_num(resolved.stop_time)} in steps of {_num(resolved.step_size)}{notes}"
        )
    else:
        print(f"valid: {len(resolved.components)} components, {len(resolved.connections)} connections" + notes)
    return EXIT_OK


DESCRIPTION = """\
Co-simulate FMI 2.0 and FMI 3.0 co-simulation FMUs: a system of them described by an SSP archive or an
SSD file (components, connections with their linear transformations, parameters), or a
single FMU, run as fmpy's simulate_fmu runs it. The master steps with a fixed communication
step (Gauss-Seidel or Jacobi) or with step-doubling error control, and writes the connected
outputs (a single FMU: its outputs) as fmpy's CSV."""

EPILOG = """\
SYSTEM: an .ssp archive, an .ssd file, or one .fmu (run alone).
Names: comp.var in a system; a single FMU's own names (h, not BouncingBall.h), its
DefaultExperiment (without stopTime: start + 1; without stepSize: fmpy's choice) and its
outputs recorded, as fmpy does.
The global options --quiet, --verbose may come before or after the command.

output: results and listings on stdout (simulate: its status line; with --output-file the
CSV goes to that file; after a failure or Ctrl-C the rows so far go to NAME.incomplete.csv);
progress, warnings (with --verbose; a repeated one once, with its count; a variable step
pinned at --min-step always, when it happens) and errors on stderr. Progress: for runs
longer than 2 s a bar on a terminal (time, steps/s, time left), else a line every 10 %
(and every minute, with the pace, while a run crawls); none with --quiet. Output to a closed
pipe (e.g. | head) is dropped; the command still completes.

exit status:
  0    done (also when an FMU ended the run itself: status "terminated")
  1    a failing FMU, a file that fails while it is written, or (--at-min-step stop) a
       variable step pinned at --min-step
  2    a bad system description, option or output file (one line; before any run)
  130  interrupted (Ctrl-C)"""


def build_parser():
    import argparse

    version = package_version("cosim")
    Parser = parser_class(NAME)
    common = _common_options(Parser, version)
    parser = Parser(
        prog="python -m cosim",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_global_options(parser, sub=False, prog="python -m cosim", version=version)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    archives = _archive_options(Parser)

    def command(name, help, description):
        return sub.add_parser(name, help=help, description=description, parents=[common, archives])

    _add_simulate_command(command)
    _add_check_commands(command)
    return parser


def _add_simulate_command(command):
    """The simulate command (``command``: adds a subcommand, returns its parser)."""
    p = command(
        "simulate",
        "co-simulate a system and print its status (CSV with --output-file)",
        "Co-simulate SYSTEM from its start to its stop time and print the final status "
        "('complete', or 'terminated' when an FMU ended the run); with --output-file "
        "write the connected outputs (a single FMU: its outputs) and --record as CSV.",
    )
    p.add_argument("system", help=".ssp, .ssd or .fmu")
    p.add_argument(
        "--start-time",
        type=float,
        default=None,
        metavar="T0",
        help="default: the system's (one FMU: its DefaultExperiment, else 0)",
    )
    p.add_argument(
        "--stop-time",
        type=float,
        default=None,
        metavar="T",
        help="default: the system's (one FMU: its DefaultExperiment, else start + 1)",
    )
    p.add_argument(
        "--step-size",
        type=float,
        default=None,
        metavar="H",
        help="communication step (default: the system's; one FMU: its DefaultExperiment, else fmpy's choice)",
    )
    from .schedule import METHODS

    p.add_argument("--method", default="gauss-seidel", choices=METHODS)
    p.add_argument(
        "--fmi-type",
        default=None,
        choices=("CoSimulation", "ModelExchange"),
        help="run the FMU (or every component of the system that names no implementation) as co-simulation "
        "or Model Exchange (default: co-simulation, or ME for an ME-only FMU; ME: CVODE, for one FMU "
        "--rtol/--atol its tolerances, default 1e-8 and 1e-10; ME components of a system are one ODE)",
    )
    _fmi3_event_options(p)
    _isolation_options(p)
    _simulate_io_options(p)
    p.set_defaults(func=cmd_simulate)


def _isolation_options(p):
    """Where the FMUs run: in this process, each in a worker process of its own (isolation), or
    the connected groups in worker processes stepping at the same time (workers)."""
    from .settings import CALL_TIMEOUT, ISOLATIONS, WORKER_KINDS

    p.add_argument(
        "--isolation",
        choices=ISOLATIONS,
        default=None,
        help="every FMU in a process of its own: a crash, abort, exit or hang of one is its error, "
        "the rows so far are kept (default: in this process)",
    )
    p.add_argument(
        "--call-timeout",
        type=float,
        default=CALL_TIMEOUT,
        metavar="SECONDS",
        help="with --isolation: the longest an FMU call may take before its process is killed (default %(default)s s)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="processes that step the system's connected groups at the same time, this one included: "
        "the same rows, sooner for long runs of several groups (default %(default)s)",
    )
    p.add_argument(
        "--worker-kind",
        choices=WORKER_KINDS,
        default="process",
        help="with --workers: the other partitions in worker processes (default) or in threads of this one "
        "(native FMUs only gain from threads)",
    )


def _fmi3_event_options(p):
    """What FMI 3.0 co-simulation FMUs may do at events: event mode, early return; and the
    tolerances of the Model Exchange components' solver."""
    p.add_argument(
        "--me-rtol",
        type=float,
        default=None,
        metavar="RTOL",
        help="Model Exchange components' solver (CVODE): relative tolerance (default 1e-8; one ME FMU: --rtol)",
    )
    p.add_argument(
        "--me-atol",
        type=float,
        default=None,
        metavar="ATOL",
        help="... and absolute tolerance, times each state's nominal (default 1e-10; one ME FMU: --atol)",
    )
    p.add_argument(
        "--no-event-mode",
        action="store_true",
        help="FMI 3.0 co-simulation FMUs that offer event mode handle their events inside their steps "
        "(default: eventModeUsed, the master handles them)",
    )
    p.add_argument(
        "--no-early-return",
        action="store_true",
        help="FMI 3.0 co-simulation FMUs that can return early never do (default: earlyReturnAllowed in "
        "fixed-step runs; the master brings every component to the time one returned at)",
    )


def _simulate_io_options(p):
    """The simulate command's options after its experiment's: start values, what to record and
    write, the variable step, the input signals."""
    p.add_argument(
        "--start-values",
        nargs="+",
        metavar="NAME=VALUE",
        help="start values: comp.var=VALUE in a system, var=VALUE for one FMU",
    )
    p.add_argument(
        "--record",
        nargs="+",
        metavar="NAME",
        help="variables to record beside the connected outputs (one FMU: its outputs)",
    )
    p.add_argument("--output-file", default=None, metavar="F.csv", help="write the results here (CSV)")
    p.add_argument(
        "--output-interval", type=float, default=None, metavar="DT", help="rows every DT (default: every step)"
    )
    _variable_step_options(p)
    p.add_argument(
        "--input-file",
        default=None,
        metavar="F.csv",
        help="input signals (fmpy's CSV: a header with time and comp.var names)",
    )


def _variable_step_options(p):
    """The simulate command's options of the variable-step algorithm (cosim.settings.VariableStep)."""
    from .settings import VARIABLE_ATOL, VARIABLE_RTOL

    p.add_argument("--variable-step", action="store_true", help="step-doubling error control")
    p.add_argument(
        "--rtol",
        type=float,
        default=None,
        help=f"variable step: relative tolerance (default {VARIABLE_RTOL}, cosim.settings.VARIABLE_RTOL)",
    )
    p.add_argument(
        "--atol",
        type=float,
        default=None,
        help=f"variable step: absolute tolerance (default {VARIABLE_ATOL}, cosim.settings.VARIABLE_ATOL)",
    )
    p.add_argument(
        "--min-step",
        type=float,
        default=None,
        help="variable step: smallest step (default: the step size without --rtol/--atol)",
    )
    p.add_argument("--max-step", type=float, default=None, help="variable step: largest step")
    p.add_argument(
        "--at-min-step",
        choices=("warn", "stop"),
        default="warn",
        help="variable step: when the step is pinned at the smallest step with the error over "
        "the tolerance (100 steps in a row), say so once and go on (warn, default) "
        "or stop with exit status 1 (stop)",
    )


def _common_options(Parser, version):
    """The parent parser of the global options (--quiet, --verbose, --version) as every command
    takes them after its name (defaults suppressed: cosim.console.add_global_options)."""
    common = Parser(add_help=False)
    add_global_options(common, sub=True, prog="python -m cosim", version=version)
    return common


def _archive_options(Parser):
    """The parent parser of every command's archive limits (--max-entry-bytes,
    --max-extract-bytes, --max-entries)."""
    from .files import MAX_ENTRIES, MAX_ENTRY_BYTES, MAX_EXTRACT_BYTES

    archives = Parser(add_help=False)
    group = archives.add_argument_group(
        "archives",
        "every .ssp and .fmu (an FMU inside an .ssp too) is read within these limits, "
        "counted while inflating; an archive over one is refused (exit 2), naming it, the entry "
        "and the option",
    )
    group.add_argument(
        "--max-entry-bytes",
        type=_size,
        default=MAX_ENTRY_BYTES,
        metavar="SIZE",
        help="what one entry may inflate to (default 256M; K, M, G: KiB, MiB, GiB)",
    )
    group.add_argument(
        "--max-extract-bytes",
        type=_size,
        default=MAX_EXTRACT_BYTES,
        metavar="SIZE",
        help="what the entries read from one archive may inflate to, in all (default 1G)",
    )
    group.add_argument(
        "--max-entries",
        type=_positive_int,
        default=MAX_ENTRIES,
        metavar="N",
        help=f"entries one archive may hold (default {MAX_ENTRIES})",
    )
    return archives


def _add_check_commands(command):
    """The commands that read a system without running it: info and validate (``command(name,
    help, description)`` adds one)."""
    p = command(
        "info",
        "components, parameters, connections, schedule, loops, warnings",
        "Read and check SYSTEM and print its components, parameters, connections (with "
        "their transformations), the Gauss-Seidel schedule, algebraic loops and warnings; "
        "for one FMU its default experiment and variables (name, type, causality, "
        "variability, start, unit, description).",
    )
    p.add_argument("system", help=".ssp, .ssd or .fmu")
    p.set_defaults(func=cmd_info)
    p = command(
        "validate",
        "read and check a system without running it",
        "Read and check everything of SYSTEM, instantiate nothing; print the warnings and a one-line verdict.",
    )
    p.add_argument("system", help=".ssp, .ssd or .fmu")
    p.set_defaults(func=cmd_validate)


def _prepare(argv):
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet and args.verbose:
        parser.error("--quiet and --verbose exclude each other")
    from . import master, schedule, single_fmu, ssp, system  # noqa: F401  (imported while Ctrl-C is deferred)

    return args


def _run(args):
    import warnings
    from .errors import CosimError, SystemDescriptionError

    caught = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warnings.showwarning = _now_or_later(caught, args)
            return args.func(args)
    except SystemDescriptionError as exc:
        say(f"{NAME}: error: {cli_words(str(exc), args)}")
        return EXIT_USAGE
    except CosimError as exc:
        text = exc if args.verbose else str(exc).splitlines()[0]
        out = getattr(args, "output_file", None)
        if out and exc.result is not None:
            text = f"{text}; the rows before it are in {_incomplete_name(out)}"
        say(f"{NAME}: failed: {text}")
        return EXIT_FAILURE
    except OSError as exc:
        out = getattr(args, "output_file", None)
        say(f"{NAME}: failed: {os_error_line(exc, [out] if out else [])}")
        return EXIT_FAILURE
    except Exception as exc:  # a bug: one line, the traceback with --verbose
        return unexpected(NAME, exc, args.verbose)
    finally:
        # simulate: with --verbose the warnings, each once (info/validate list them on stdout)
        if args.verbose and args.func is cmd_simulate:
            for line in collapsed(str(w.message) for w in caught):
                say(f"{NAME}: warning: {line}")


def _now_or_later(caught, args):
    """A ``warnings.showwarning``: a pinned variable step (MinStepWarning) is said when it
    happens (not with --quiet), every other warning kept for the end (--verbose)."""
    from .errors import MinStepWarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, MinStepWarning):
            if not args.quiet:
                say(f"{NAME}: warning: {message}")
            return
        caught.append(warnings.WarningMessage(message, category, filename, lineno, file, line))

    import warnings

    return show


def main(argv=None):
    """The command line; returns the exit status (see :func:`command_main`)."""
    _INTERRUPTED["text"] = None
    return command_main(argv, NAME, _prepare, _run, interrupted_text=lambda: _INTERRUPTED["text"] or "interrupted")
