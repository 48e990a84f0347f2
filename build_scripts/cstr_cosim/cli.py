"""``cstr-cosim`` (also ``python -m cstr_cosim``): build the CSTR's FMUs and closed-loop SSP,
run the case studies, list the shipped cases and studies, sweep a study on Dask, benchmark
the master. The options users read (version, quiet/verbose, progress, one-line errors,
output that survives ``| head``) follow the same rules as ``python -m cosim`` and use its
console (:mod:`cosim.console`); this module imports nothing heavy before :func:`main` runs, so
that a Ctrl-C at any moment ends in one line and exit status 130."""

import os
import sys

from cosim.console import EXIT_FAILURE, EXIT_USAGE, hold_interrupts  # (the standard library only)

NAME = "cstr-cosim"


class UsageError(ValueError):
    """A command-line option that cannot work."""


def _int_at_least(minimum, valid):
    """An argparse type: an integer >= ``minimum`` (``valid`` says what is)."""

    def parse(text):
        import argparse

        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below {minimum} (valid: {valid})")
        return value

    return parse


_non_negative_int = _int_at_least(0, "0 for serial, N >= 1 workers")
_positive_int = _int_at_least(1, "N >= 1 processes")


def _positive_seconds(text):
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (value > 0 and value < 3600):
        raise argparse.ArgumentTypeError(f"{value} (valid: seconds > 0 and < 3600)")
    return value


def _progress(args, label, unit="time"):
    """None with --quiet; else a bar on a terminal, or a line every 10 % (from the start with
    --verbose, else once the run has taken 2 s: short runs print none)."""
    if args.quiet:
        return None
    from cosim.console import PROGRESS_AFTER, Progress

    return Progress(label, unit, bar_after=0.0, lines_after=0.0 if args.verbose else PROGRESS_AFTER)


def _log(args):
    """Where the chatter goes (``built ...``, bench repetitions): stdout, nowhere with --quiet."""
    return (lambda *a, **k: None) if args.quiet else print


def _check_artifacts(path):
    """--artifacts must be a folder, or creatable, and writable: checked before any work."""
    import errno
    from pathlib import Path

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--artifacts {path}: is a file, not a folder")
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise UsageError(f"--artifacts {path}: {existing} is a file, not a folder")
    if existing.exists() and not os.access(existing, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(existing))


def cmd_build(args):
    from pathlib import Path
    from cstr_cosim.runner import FMU_SETS, ensure_built

    built = []
    log = built.append if args.quiet else print
    ensure_built(args.artifacts, force=True, log=log, fmi=None)
    if args.quiet:
        paths = [Path(line.split(" ", 1)[1]) for line in built]  # "built PATH"
        sets = [
            (v, sum(1 for p in paths if p.suffix == ".fmu" and p.parent.name == folder), folder)
            for v, (folder, _, _) in FMU_SETS.items()
        ]
        print(
            f"built {' and '.join(f'{n} FMI {v}.0 FMUs in {Path(args.artifacts) / f}' for v, n, f in sets)}, "
            f"and {sum(1 for p in paths if p.suffix == '.ssp')} closed-loop SSPs in {Path(args.artifacts) / 'ssp'}"
        )
    return 0


def cmd_list(args):
    from cstr_cosim.cases import list_cases, load_case
    from cstr_cosim.studies import list_studies, load_study

    print("cases (cstr-cosim run CASE):")
    for name in list_cases():
        print(f"  {name:16} {load_case(name).description}")
    print("studies (cstr-cosim sweep STUDY):")
    for name in list_studies():
        study = load_study(name)
        print(f"  {name:16} {len(study.runs):4d} runs  {study.description}")
    return 0


def _summary(docs):
    head = (
        f"{'case':14} {'law':7} {'settle w2':>9} {'overshoot w2 %':>14} {'final w2':>10} "
        f"{'final u':>10} {'peak |u|':>9} {'err cont w2':>11} {'err ZOH w2':>10}"
    )
    print(head)
    print("-" * len(head))
    for d in docs:
        m = d["metrics"]
        settle = m["settling_time"]["w2"]
        settle = "not settled" if settle is None else f"{settle:.3f}"
        print(
            f"{d['case']:14} {d['law']:7} {settle:>9} {m['overshoot']['w2']:14.3f} "
            f"{m['final']['w2']:10.6f} {m['final']['u']:10.6f} {m['peak_abs_u']:9.4f} "
            f"{m['max_abs_error_continuous']['w2']:11.2e} {m['max_abs_error_sampled']['w2']:10.2e}"
        )


def cmd_run(args):
    from cstr_cosim.cases import list_cases, load_case
    from cstr_cosim.report import write_report
    from cstr_cosim.runner import run_cases

    names = args.cases or list(list_cases())
    cases = [load_case(n) for n in names]  # every case file is checked first
    docs = run_cases(cases, args.artifacts, progress=lambda name: _progress(args, name), log=_log(args), fmi=args.fmi)
    _summary(docs)
    print(f"wrote {write_report(args.artifacts)}")
    return 0


def cmd_sweep(args):
    from cstr_cosim.runner import ensure_built_for
    from cstr_cosim.studies import load_study
    import logging

    # failures come back as rows; --verbose: distributed's warnings too
    logging.getLogger("distributed").setLevel(logging.WARNING if args.verbose else logging.CRITICAL)
    study = load_study(args.study)  # every setting is checked before any run
    security = _sweep_security(args)
    fmu_dir, _ = ensure_built_for(args.artifacts, study.cases, log=_log(args))
    fmu_dir = fmu_dir.resolve()
    _sweep_placement(args, study, fmu_dir)
    progress = _progress(args, study.name, "runs")
    serial = _sweep_serially(args, study)
    out = args.artifacts / "studies" / study.name
    rows = _sweep_rows(args, study, fmu_dir, out, (serial, security, progress))
    return _sweep_outputs(args, study, rows, out)


def _sweep_security(args):
    """The TLS settings for ``--scheduler`` (its address checked first); None without one,
    where the TLS options are a usage error."""
    from cstr_cosim.cluster import check_address, user_security

    if args.scheduler:
        check_address(args.scheduler)
        return user_security(args.tls_ca_file, args.tls_cert, args.tls_key)
    if any((args.tls_ca_file, args.tls_cert, args.tls_key)):
        raise UsageError(
            "--tls-ca-file/--tls-cert/--tls-key need --scheduler (the embedded "
            "cluster makes its own temporary credentials)"
        )
    return None


def _sweep_placement(args, study, fmu_dir):
    """Where every run's FMUs run (``--isolate``, ``--run-workers``); with run workers, the Dask
    workers beside them: their product within the cores unless ``--workers`` asks for more
    (issue 30 item 5), the choice said once."""
    from cstr_cosim.case_run import Placement

    study.placement = Placement("process" if args.isolate else None, args.run_workers)
    if args.run_workers == 1:
        return
    from cstr_cosim.study_executors import dask_workers, run_workers_used

    used = run_workers_used(study, fmu_dir, args.run_workers)
    cores = os.cpu_count() or 1
    if args.scheduler:
        where = f"each run on {_count(used, 'process')} of a worker of {args.scheduler}"
    else:
        args.workers, over = dask_workers(cores, used, args.workers)
        dask = _count(args.workers, "Dask worker") if args.workers else "no Dask worker (serially here)"
        over = ", over the cores as asked" if over else ""
        where = f"{dask} x {_count(used, 'run worker')} on {cores} cores{over}"
    if used < args.run_workers:
        where += f" (--run-workers {args.run_workers}: a run of this study steps on at most {_count(used, 'process')})"
    if not args.quiet:
        print(f"sweep {study.name}: {where}")


def _count(n, thing):
    return f"{n} {thing}{'' if n == 1 else ('es' if thing.endswith('s') else 's')}"


def _sweep_serially(args, study):
    """Whether the sweep runs serially here (``--workers 0``, or left to choose and the
    embedded cluster would not pay off); says where it runs."""
    serial = args.workers == 0 and not args.scheduler
    if args.workers is None and not args.scheduler:
        from cstr_cosim.study_executors import cluster_pays_off

        pays, why = cluster_pays_off(study, os.cpu_count() or 1)
        if not pays:
            serial = True
            if not args.quiet:
                print(
                    f"sweep {study.name}: {len(study.runs)} runs serially here: {why} "
                    f"(--workers N for the cluster anyway)"
                )
    where = args.scheduler or (
        f"{args.workers} local worker processes" if args.workers else "one local worker process per core"
    )
    if not args.quiet and not (serial and args.workers is None):
        print(f"sweep {study.name}: {len(study.runs)} runs on {'serial' if serial else where}")
    return serial


def _sweep_kept(args, study, out, key):
    """The rows of an earlier interrupted sweep to keep (none with ``--no-resume``); says
    what was done with its partial table."""
    from cstr_cosim.study_outputs import PARTIAL, resumable_rows

    kept, note = ([], None) if args.no_resume else resumable_rows(study, out, key)
    if args.no_resume and (out / PARTIAL).is_file():
        note = f"{out / PARTIAL} not resumed (--no-resume): replaced"
    if note and not args.quiet:
        print(f"sweep {study.name}: {note}")
    return kept


def _sweep_rows(args, study, fmu_dir, out, how):
    """Every run's row in run order: the kept ones and the rest run serially or on Dask, each
    written to the partial table as it comes (kept there when the sweep is interrupted).
    ``how``: (serially?, the TLS settings, the progress display)."""
    from cstr_cosim.study_executors import run_dask, run_serial
    from cstr_cosim.study_outputs import PartialTable, settings_key

    key = settings_key(study, fmu_dir)
    kept = _sweep_kept(args, study, out, key)
    done = frozenset(r["run"] for r in kept)
    serial, security, progress = how
    with PartialTable(study, out, key, kept) as partial:
        try:
            if len(done) == len(study.runs):
                rows = []
            elif serial:
                rows = run_serial(study, fmu_dir, progress, on_row=partial, skip=done)
            else:
                # the embedded cluster's processes ignore Ctrl-C (this process closes them)
                # held back, not ignored: the cluster's workers and its event loop inherit the blocked
                # mask and never see a Ctrl-C, which stops this process alone (it closes the
                # cluster); one pressed meanwhile is raised the moment the work is submitted
                restore = hold_interrupts() if not args.scheduler else (lambda: None)
                try:
                    rows = run_dask(
                        study,
                        fmu_dir,
                        workers=args.workers,
                        scheduler=args.scheduler,
                        security=security,
                        connect_timeout=args.connect_timeout,
                        progress=progress,
                        on_row=partial,
                        on_submitted=restore,
                        skip=done,
                    )
                finally:
                    restore()
        except BaseException:
            if partial.rows:
                print(
                    f"{NAME}: {partial.rows} finished runs kept in {partial.path} (a rerun with the same "
                    "settings resumes from them)",
                    file=sys.stderr,
                )
            raise
    return sorted(kept + rows, key=lambda r: r["run"])


def _sweep_outputs(args, study, rows, out):
    """The study's outputs and the report written, the outcome said; the exit status (failure
    when runs were lost to the infrastructure)."""
    from cstr_cosim.report import write_report
    from cstr_cosim.row_status import RowStatus
    from cstr_cosim.study_outputs import write_outputs

    doc = write_outputs(study, rows, out)
    failed = sum(r["status"] == RowStatus.FAILED for r in rows)
    infra = [r for r in rows if r["status"] == RowStatus.INFRA]
    print(
        f"{doc['runs']} runs: {doc['runs'] - doc['failed']} ok, {failed} failed (the model's outcome), "
        f"{len(infra)} lost to infrastructure; wrote {out}/results.csv"
    )
    print(f"wrote {write_report(args.artifacts)}")
    if infra:
        print(
            f"{NAME}: failed: {len(infra)} of {len(rows)} runs failed for infrastructure reasons "
            f"(first: run {infra[0]['run']}: {infra[0]['error']})",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    return 0


def cmd_all(args):
    """Every generated artifact: each shipped study (serially with --workers 0), then every
    shipped case (report.md last includes them all)."""
    import argparse
    from cstr_cosim.studies import list_studies

    status = 0
    for name in list_studies():
        sweep = argparse.Namespace(
            **vars(args),
            study=name,
            scheduler=None,
            connect_timeout=5.0,
            tls_ca_file=None,
            tls_cert=None,
            tls_key=None,
            no_resume=False,
            isolate=False,
            run_workers=1,
        )
        status = max(status, cmd_sweep(sweep))
    run = argparse.Namespace(**vars(args), cases=[], fmi=2)
    return max(status, cmd_run(run))


def cmd_bench(args):
    from cstr_cosim.bench import missed, run_bench, table

    if args.repeats < 1 or args.sweep_runs < 1:
        raise UsageError("--repeats and --sweep-runs must be >= 1")
    if args.memory_steps < 1000:
        raise UsageError(f"--memory-steps {args.memory_steps}: must be >= 1000 (the baseline run's steps)")
    doc = run_bench(
        args.artifacts, repeats=args.repeats, sweep_runs=args.sweep_runs, memory_steps=args.memory_steps, log=_log(args)
    )
    print(table(doc))
    print(f"wrote {args.artifacts / 'bench' / 'bench.json'}")
    if args.check:
        misses = missed(doc)
        for line in misses:
            print(f"{NAME}: target missed: {line}", file=sys.stderr)
        return EXIT_FAILURE if misses else 0
    return 0


def cmd_crosscheck(args):
    from cstr_cosim.crosscheck import EXPORTER, FAILED, CrosscheckError, CrosscheckFailure, run

    try:
        outcomes, (fmus, results, problems) = run(args.dir, args.artifacts, args.reference_fmus, log=_log(args))
    except CrosscheckError as exc:
        raise UsageError(str(exc)) from None
    except CrosscheckFailure as exc:
        print(f"{NAME}: failed: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    for exporter, model, outcome, reason in outcomes:
        print(f"{exporter:15} {model:14} {outcome:9} {reason}")
    print(f"fmpy validate_vendor_repo: {fmus} FMUs, {results} results, {len(problems)} problems; wrote {args.dir}")
    status = 0
    for problem in problems:
        print(f"{NAME}: failed: {problem}", file=sys.stderr)
        status = EXIT_FAILURE
    ours = [m for e, m, o, _ in outcomes if e == EXPORTER and o == FAILED]
    if ours:
        print(f"{NAME}: failed: our own FMUs fail the round trip through cosim: {', '.join(ours)}", file=sys.stderr)
        status = EXIT_FAILURE
    return status


DESCRIPTION = """\
The isothermal CSTR under exact feedback linearization, as FMI 2.0 and FMI 3.0
co-simulation FMUs (reactor, controller, linear controller, reference, sensor) on the cosim
master: build the FMUs and the closed-loop SSPs, run the case studies (traces, metrics,
figures, a report),
list the shipped cases and studies, sweep a study on dask.distributed, regenerate every
artifact (all), benchmark, write an FMI Cross-Check tree (crosscheck)."""

EPILOG = """\
The global options --artifacts, --quiet, --verbose may come before or after the command
(cstr-cosim run case1 --artifacts DIR = cstr-cosim --artifacts DIR run case1).

outputs, under --artifacts (default ./artifacts), each file written atomically:
  build   fmus/*.fmu (FMI 2.0), fmus3/*.fmu (FMI 3.0), ssp/CSTRClosedLoop.ssp (SSP 1.0),
          ssp/CSTRClosedLoopFMI3.ssp (SSP 2.0) and ssp/CSTRClosedLoopME.ssp (SSP 2.0, Model
          Exchange) (run, sweep and bench build what they use when missing or stale)
  run     results/<case>.csv and .json, figures/<case>_states.png and _input.png,
          report.md; on stdout a summary table
  sweep   studies/<study>/ (results.csv, summary.json, section.md, figures), report.md
  all     everything sweep (each shipped study) and run (every shipped case) write
  bench   bench/bench.json; on stdout the table
  crosscheck DIR (not under --artifacts): fmus/2.0/cs/linux64/cstr-cosim/<version>/ and
          results/2.0/cs/linux64/cosim/<version>/ in the fmi-cross-check layout
Results go to stdout; progress, warnings and errors to stderr. Progress is a bar on a
terminal, else a line every 10 % of a run (or sweep) that has taken more than 2 s (from the
start with --verbose), and every minute while it crawls; none with --quiet. Output to a closed pipe (e.g. | head) is
dropped; the command still completes its work.

exit status:
  0    done
  1    failed: a failing FMU, runs lost to the infrastructure, an unreachable scheduler,
       a file that cannot be written (full disk, no permission), a missed bench target
       (--check); the complete files of what finished are kept
  2    usage error: a bad option, or a bad case or study file (one line naming the file
       and the key)
  130  interrupted (Ctrl-C); the complete files of what finished are kept"""


def build_parser():
    import argparse
    from pathlib import Path
    from cosim.console import add_global_options, package_version, parser_class

    version = package_version("cstr_cosim")
    Parser = parser_class(NAME)

    def global_options(parser, sub):
        add_global_options(parser, sub=sub, prog=NAME, version=version)
        parser.add_argument(
            "--artifacts",
            type=Path,
            metavar="DIR",
            default=argparse.SUPPRESS if sub else Path("artifacts"),
            help="output folder (default: ./artifacts)",
        )

    common = Parser(add_help=False)
    global_options(common, True)
    parser = Parser(
        prog=NAME, description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    global_options(parser, False)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, func, help, description, writes=True):
        p = sub.add_parser(name, help=help, description=description, parents=[common])
        p.set_defaults(func=func, writes=writes)
        return p

    _run_commands(command)
    _sweep_commands(command)
    _tool_commands(command)
    return parser


def _run_commands(command):
    """build, run, list (``command``: adds a subcommand, returns its parser)."""
    command(
        "build",
        cmd_build,
        "build every FMU (FMI 2.0 and 3.0) and the closed-loop SSPs (always)",
        "Build the FMUs (Reactor, Controller, LinearController, Reference, Sensor) as FMI 2.0 "
        "into ARTIFACTS/fmus/ and as FMI 3.0 into ARTIFACTS/fmus3/, and the closed-loop SSPs "
        "ARTIFACTS/ssp/CSTRClosedLoop.ssp (SSP 1.0, FMI 2.0) and "
        "ARTIFACTS/ssp/CSTRClosedLoopFMI3.ssp (SSP 2.0, FMI 3.0) and ARTIFACTS/ssp/CSTRClosedLoopME.ssp "
        "(SSP 2.0, FMI 3.0, reactor and controller as Model Exchange), even when they are up to "
        "date (run, sweep and bench build only what is missing or stale).",
    )
    p = command(
        "run",
        cmd_run,
        "run cases (all shipped ones when none is named): traces, metrics, figures, report",
        "Run each CASE (default: every shipped case): co-simulate it and its variants, "
        "compare with the continuous-time and sampled-data references, write "
        "ARTIFACTS/results/<case>.csv and .json and ARTIFACTS/figures/<case>_*.png, "
        "then rewrite ARTIFACTS/report.md and print a summary table. Every case file "
        "is checked before anything runs.",
    )
    p.add_argument(
        "cases", nargs="*", metavar="CASE", help="a shipped case's name (see 'cstr-cosim list') or a case file (.toml)"
    )
    p.add_argument(
        "--fmi",
        type=int,
        choices=(2, 3),
        default=2,
        help="the FMU set to co-simulate: 2 (FMI 2.0, ARTIFACTS/fmus/, default) or 3 "
        "(FMI 3.0, ARTIFACTS/fmus3/); the traces are the same",
    )
    command(
        "list",
        cmd_list,
        "the shipped cases and studies, with their descriptions",
        "List the shipped cases (for 'cstr-cosim run') and studies (for 'cstr-cosim "
        "sweep', with their number of runs).",
        writes=False,
    )


def _sweep_commands(command):
    """sweep, all."""
    _sweep_command(command)
    _all_command(command)


def _sweep_command(command):
    """sweep: the study, the workers, the cluster, resuming."""
    p = command(
        "sweep",
        cmd_sweep,
        "run a study's co-simulations on dask.distributed (or serially)",
        "Run every co-simulation of STUDY on an embedded secure Dask cluster (default), "
        "on an existing scheduler (--scheduler) or serially here (--workers 0); write "
        "ARTIFACTS/studies/<study>/ and rewrite ARTIFACTS/report.md. A run whose model "
        "fails is a row of the table; runs lost to the infrastructure make the exit "
        "status 1.",
    )
    p.add_argument(
        "study", metavar="STUDY", help="a shipped study's name (see 'cstr-cosim list') or a study file (.toml)"
    )
    p.add_argument(
        "--workers",
        type=_non_negative_int,
        default=None,
        help="local worker processes (default: one per core; 0: run serially here)",
    )
    p.add_argument(
        "--isolate",
        action="store_true",
        help="every run's FMUs each in a process of its own: an FMU that crashes fails its run "
        "(a row with the error), not the worker (default: in the worker's process)",
    )
    p.add_argument(
        "--run-workers",
        type=_positive_int,
        default=1,
        metavar="N",
        help="processes that step each run's components at the same time (cosim's workers=N; "
        "default 1); the Dask workers are then as many as fit the cores beside them, unless --workers says",
    )
    _cluster_options(p)
    p.add_argument(
        "--no-resume",
        action="store_true",
        help="run every run, ignoring the rows of an interrupted sweep of the same "
        "settings in ARTIFACTS/studies/<study>/results.partial.csv (by default a "
        "rerun keeps them and runs the rest; other settings: the file is replaced)",
    )


def _cluster_options(p):
    """sweep's options of an existing Dask cluster: its address, the time to reach it, TLS."""
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tls://HOST:8786 (its workers need only "
        "the installed package: FMUs and cases travel with the work)",
    )
    p.add_argument(
        "--connect-timeout",
        type=_positive_seconds,
        default=5.0,
        metavar="SECONDS",
        help="give up on an unreachable scheduler after this long (default 5)",
    )
    p.add_argument(
        "--tls-ca-file",
        default=None,
        metavar="PEM",
        help="CA certificate of an existing TLS cluster (default: Dask's configuration)",
    )
    p.add_argument("--tls-cert", default=None, metavar="PEM", help="client certificate for --scheduler")
    p.add_argument(
        "--tls-key", default=None, metavar="PEM", help="client key for --scheduler (when not inside --tls-cert)"
    )


def _all_command(command):
    """all: every shipped study, then every case."""
    p = command(
        "all",
        cmd_all,
        "regenerate everything: every shipped study, then every case",
        "Regenerate every generated artifact under ARTIFACTS: sweep each shipped study "
        "(as 'cstr-cosim sweep STUDY'), then run every shipped case (as 'cstr-cosim "
        "run'); report.md then holds them all. This is what the committed artifacts/ "
        "come from.",
    )
    p.add_argument(
        "--workers",
        type=_non_negative_int,
        default=None,
        help="local worker processes for the studies (default: one per core; 0: serially here)",
    )


def _tool_commands(command):
    """bench, crosscheck."""
    from pathlib import Path

    p = command(
        "bench",
        cmd_bench,
        "benchmark the master against the FMI floor and simulate_ssp",
        "Measure the master's cost per step against the bare FMI calls (the floor) and "
        "fmpy's simulate_ssp, FMU load time, a ring of feedthrough FMUs, 'cstr-cosim "
        "run', memory and sweep throughput; print the table and write "
        "ARTIFACTS/bench/bench.json.",
    )
    p.add_argument("--repeats", type=int, default=5, help="repetitions, >= 1 (medians are reported; default 5)")
    p.add_argument("--sweep-runs", type=int, default=48, help="co-simulations per sweep batch, >= 1 (default 48)")
    p.add_argument(
        "--memory-steps", type=int, default=10**6, help="steps of the memory measurement, >= 1000 (default 1000000)"
    )
    p.add_argument("--check", action="store_true", help="exit 1 when a target is missed, naming it")
    p = command(
        "crosscheck",
        cmd_crosscheck,
        "the FMI Cross-Check: export our FMUs, import the Reference FMUs and ours with cosim",
        "Write DIR in the fmi-cross-check layout: our Reactor, Controller and Reference "
        "FMUs with _in.csv, _ref.csv, _ref.opt and README.md under "
        "fmus/2.0/cs/linux64/cstr-cosim/<version>/; then import every model of those "
        "exporters with the cosim master and write passed, failed or rejected (fmpy's "
        "validate_result decides), <Model>_out.csv and README.md under "
        "results/2.0/cs/linux64/cosim/<version>/<exporter>/<version>/<Model>/; finally "
        "check the tree with fmpy's validate_vendor_repo. Exit status 1 when the "
        "validator finds a problem or one of our own FMUs fails its round trip; a "
        "failed or rejected import is a result, not an error.",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="a new or empty folder, or one an earlier crosscheck wrote")
    p.add_argument(
        "--reference-fmus",
        type=Path,
        default=None,
        metavar="SRC",
        help="a folder of Reference FMUs (<Model>.fmu with <Model>_out.csv, as they "
        "ship) to import too, placed as exporter Reference-FMUs",
    )


_INTERRUPTED = {
    "run": "interrupted; files of the cases already done are complete",
    "sweep": "interrupted",
    "all": "interrupted; files of what is done are complete",
}
# what each command imports, imported while Ctrl-C is deferred (see cosim.console.defer_interrupts)
_IMPORTS = {
    "build": ["cstr_cosim.runner", "cstr_cosim.fmu_build.build", "cstr_cosim.fmu_build.closed_loop"],
    "run": ["cstr_cosim.runner", "cstr_cosim.report"],
    "list": ["cstr_cosim.studies"],
    "sweep": [
        "cstr_cosim.studies",
        "cstr_cosim.study_executors",
        "cstr_cosim.study_outputs",
        "cstr_cosim.report",
        "distributed",
    ],
    "all": [
        "cstr_cosim.runner",
        "cstr_cosim.report",
        "cstr_cosim.studies",
        "cstr_cosim.study_executors",
        "cstr_cosim.study_outputs",
        "distributed",
    ],
    "bench": ["cstr_cosim.bench"],
    "crosscheck": ["cstr_cosim.crosscheck", "cstr_cosim.runner"],
}
_state = {"command": None}


def _without_staging(path):
    """A path inside a case's staging folder (``.CASE.staging.PID.XXXX/``, see
    cstr_cosim.outputs) as the path it is moved to."""
    import re
    from pathlib import Path

    return Path(*[p for p in Path(path).parts if not re.fullmatch(r"\.[^/]+\.staging\.[^/]+", p)])


def _prepare(argv):
    """Parse the arguments and import what the command needs (Ctrl-C is deferred meanwhile)."""
    import importlib

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet and args.verbose:
        parser.error("--quiet and --verbose exclude each other")
    _state["command"] = args.command
    for name in _IMPORTS.get(args.command, ()):
        if name != "distributed" or args.workers != 0 or getattr(args, "scheduler", None):
            importlib.import_module(name)
    return args


def _run(args):
    from cosim.console import os_error_line, say, unexpected
    from cosim.errors import CosimError, SystemDescriptionError
    from cstr_cosim.cases import CaseError
    from cstr_cosim.cluster import ClusterUnavailable, SchedulerAddressError
    from cstr_cosim.text_files import NotUtf8Error
    from cstr_sfl import ParameterError

    try:
        if args.writes:
            _check_artifacts(args.artifacts)
        return args.func(args)
    except (CaseError, SystemDescriptionError, ParameterError, SchedulerAddressError, UsageError, NotUtf8Error) as exc:
        say(f"{NAME}: error: {exc}")
        return EXIT_USAGE
    except UnicodeDecodeError as exc:  # a reader that did not name its file
        say(f"{NAME}: error: an input file: is not UTF-8 text ({exc.reason} at byte {exc.start})")
        return EXIT_USAGE
    except ClusterUnavailable as exc:
        say(f"{NAME}: failed: {exc}")
        return EXIT_FAILURE
    except CosimError as exc:
        say(f"{NAME}: failed: {exc if args.verbose else str(exc).splitlines()[0]}")
        return EXIT_FAILURE
    except OSError as exc:  # cannot write: permission, full disk, ...
        if args.verbose:
            import traceback

            traceback.print_exc()
        say(f"{NAME}: failed: {os_error_line(exc, [args.artifacts], display=_without_staging)}")
        return EXIT_FAILURE
    except Exception as exc:  # a bug: one line, the traceback with --verbose
        return unexpected(NAME, exc, args.verbose)


def main(argv=None):
    """The command line; returns the exit status. ``argv=None``: the process's own arguments.

    Everything runs inside the Ctrl-C handling of :func:`cosim.console.command_main`: while the
    arguments are parsed and the modules imported a Ctrl-C is only noted (an import cut by
    KeyboardInterrupt can leave a C extension half-initialised, whose errors would no longer
    look like Ctrl-C) and acted on right after; a second Ctrl-C then ends the process at once."""
    from cosim.console import command_main

    return command_main(argv, NAME, _prepare, _run, lambda: _INTERRUPTED.get(_state["command"], "interrupted"))


if __name__ == "__main__":
    sys.exit(main())
