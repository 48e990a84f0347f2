"""``python -m cosim``: the generic master's command line, in fmpy's style.

    python -m cosim simulate SYSTEM [--stop-time T] [--step-size H] [--method M]
                             [--start-values comp.var=VALUE ...] [--record comp.var ...]
                             [--output-file F.csv] [--output-interval DT] [--variable-step]
    python -m cosim info SYSTEM        # components, connections, schedule, loops, warnings
    python -m cosim validate SYSTEM    # read and check everything, instantiate nothing

SYSTEM is an ``.ssp`` archive, an ``.ssd`` file, or one ``.fmu`` (run alone). Exit status:
0 done (also when an FMU ended the run itself: status "terminated"), 1 a failing FMU, 2 a
bad system description or option, 130 interrupted.
"""
import argparse
import math
import sys
import warnings
from pathlib import Path

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPT = 0, 1, 2, 130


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
    print(f"cosim: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def _load(path):
    from .ssp import load_system
    from .system import Component, System
    p = Path(path)
    if p.suffix.lower() == ".fmu":
        return System([Component(p.stem, p)], name=p.stem)
    return load_system(p)


PROGRESS_AFTER = 2.0        # seconds: short runs print no progress


def _progress():
    """Progress on stderr for runs longer than a few seconds: a bar on a terminal, else a
    line about every 10 %."""
    import time
    start = time.monotonic()
    tty = sys.stderr.isatty()
    state = {"next": 0.1}

    def show(t, stop):
        if time.monotonic() - start < PROGRESS_AFTER:
            return
        frac = min(1.0, t / stop) if stop else 1.0
        if tty:
            sys.stderr.write(f"\rcosim [{'#' * int(frac * 30):<30}] {frac:4.0%}" + ("\n" if frac >= 1.0 else ""))
            sys.stderr.flush()
        elif frac >= state["next"] - 1e-12:
            print(f"cosim: t = {t:.6g} of {stop:.6g} ({frac:.0%})", file=sys.stderr)
            state["next"] = math.floor(frac * 10 + 1e-9) / 10 + 0.1
    return show


def cmd_simulate(args):
    from .master import simulate
    system = _load(args.system)
    try:
        res = simulate(system, start_time=args.start_time, stop_time=args.stop_time,
                       step_size=args.step_size, method=args.method,
                       parameters=_start_values(args.start_values), record=args.record or (),
                       output_interval=args.output_interval, output_file=args.output_file,
                       variable_step=args.variable_step, progress=None if args.quiet else _progress())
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


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m cosim", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="exit status: 0 done, 1 a failing FMU, 2 bad input, 130 interrupted")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("simulate", help="co-simulate a system and write its result")
    p.add_argument("system", help=".ssp, .ssd or .fmu")
    p.add_argument("--start-time", type=float, default=None)
    p.add_argument("--stop-time", type=float, default=None)
    p.add_argument("--step-size", type=float, default=None, help="communication step")
    p.add_argument("--method", default="gauss-seidel", choices=("gauss-seidel", "jacobi"))
    p.add_argument("--start-values", nargs="+", metavar="comp.var=VALUE", help="start values")
    p.add_argument("--record", nargs="+", metavar="comp.var", help="variables to record beside the connected outputs")
    p.add_argument("--output-file", default=None, metavar="F.csv")
    p.add_argument("--output-interval", type=float, default=None)
    p.add_argument("--variable-step", action="store_true", help="step-doubling error control")
    p.add_argument("--quiet", action="store_true", help="no progress")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("info", help="components, connections, schedule, algebraic loops, warnings")
    p.add_argument("system")
    p.set_defaults(func=cmd_info)
    p = sub.add_parser("validate", help="read and check a system without running it")
    p.add_argument("system")
    p.set_defaults(func=cmd_validate)
    args = parser.parse_args(argv)

    from .errors import CosimError, SystemDescriptionError
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # listed by info/validate instead
            return args.func(args)
    except SystemDescriptionError as exc:
        print(f"cosim: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except CosimError as exc:
        print(f"cosim: failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("\ncosim: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except OSError as exc:
        print(f"cosim: failed: {exc}", file=sys.stderr)
        return EXIT_FAILURE
