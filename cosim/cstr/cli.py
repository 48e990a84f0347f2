"""``cstr-cosim``: build the FMUs, run the case studies, list them (and, later, sweeps and
benchmarks). Also ``python -m cstr_cosim``."""
import argparse
import sys
from pathlib import Path

EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPT = 1, 2, 130


class UsageError(ValueError):
    """A command-line option that cannot work."""


def _non_negative_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is below 0 (valid: 0 for serial, N >= 1 workers)")
    return value


def _positive_seconds(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (value > 0 and value < 3600):
        raise argparse.ArgumentTypeError(f"{value} (valid: seconds > 0 and < 3600)")
    return value


def _progress(label):
    if not sys.stderr.isatty():
        return None
    state = {"last": -1}

    def show(t, stop):
        pct = min(100, int(100 * t / stop)) if stop else 100
        if pct != state["last"]:
            state["last"] = pct
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\r{label:>14} [{bar:<25}] {pct:3d}%")
            if pct >= 100:
                sys.stderr.write("\n")
            sys.stderr.flush()
    return show


def cmd_build(args):
    from cstr_cosim.runner import ensure_built
    ensure_built(args.artifacts, force=True)
    return 0


def cmd_list(args):
    from cstr_cosim.cases import list_cases, load_case
    from cstr_cosim.studies import list_studies, load_study
    print("cases:")
    for name in list_cases():
        print(f"  {name:16} {load_case(name).description}")
    print("studies (cstr-cosim sweep STUDY):")
    for name in list_studies():
        study = load_study(name)
        print(f"  {name:16} {len(study.runs):4d} runs  {study.description}")
    return 0


def _summary(docs):
    head = f"{'case':14} {'law':7} {'settle w2':>9} {'overshoot w2 %':>14} {'final w2':>10} " \
           f"{'final u':>10} {'peak |u|':>9} {'err cont w2':>11} {'err ZOH w2':>10}"
    print(head)
    print("-" * len(head))
    for d in docs:
        m = d["metrics"]
        print(f"{d['case']:14} {d['law']:7} {m['settling_time']['w2']:9.3f} {m['overshoot']['w2']:14.3f} "
              f"{m['final']['w2']:10.6f} {m['final']['u']:10.6f} {m['peak_abs_u']:9.4f} "
              f"{m['max_abs_error_continuous']['w2']:11.2e} {m['max_abs_error_sampled']['w2']:10.2e}")


def cmd_run(args):
    from cstr_cosim.cases import list_cases, load_case
    from cstr_cosim.report import write_report
    from cstr_cosim.runner import run_case
    from cstr_cosim.runner import submit_references
    names = args.cases or list(list_cases())
    cases = [load_case(n) for n in names]           # every case file is checked first
    docs = []
    # the references need only the cases: a second process computes them all while this one
    # co-simulates (forked before any FMU is loaded here)
    pool = _reference_pool()
    try:
        futures = [submit_references(pool, case) for case in cases]
        drawn = []
        for case, refs in zip(cases, futures):
            print(f"running {case.name}: {case.description}")
            docs.append(run_case(case, args.artifacts, progress=_progress(case.name), references=refs,
                                 pool=pool, background=drawn))
        from cstr_cosim.runner import draw_case_figures
        for future, figure_args in reversed(drawn):  # idle here now: draw what has not started
            if future.cancel():
                draw_case_figures(*figure_args)
        for future, _ in drawn:                      # every figure is written before the report
            if not future.cancelled():
                future.result()
    except BaseException:                           # Ctrl-C or a failure: drop what is pending
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    _summary(docs)
    print(f"wrote {write_report(args.artifacts)}")
    return 0


def _reference_pool():
    """One worker process for the references (fork where the platform has it)."""
    import concurrent.futures
    import multiprocessing
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    return concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context(method))


def cmd_sweep(args):
    from cstr_cosim.cluster import check_address, user_security
    from cstr_cosim.report import write_report
    from cstr_cosim.runner import ensure_built
    from cstr_cosim.studies import (STATUS_FAILED, STATUS_INFRA, PartialTable, load_study, run_dask,
                                    run_serial, write_outputs)
    import logging
    logging.getLogger("distributed").setLevel(logging.CRITICAL)   # failures come back as rows
    study = load_study(args.study)                  # every setting is checked before any run
    security = None
    if args.scheduler:
        check_address(args.scheduler)
        security = user_security(args.tls_ca_file, args.tls_cert, args.tls_key)
    elif any((args.tls_ca_file, args.tls_cert, args.tls_key)):
        raise UsageError("--tls-ca-file/--tls-cert/--tls-key need --scheduler (the embedded "
                         "cluster makes its own temporary credentials)")
    fmu_dir, _ = ensure_built(args.artifacts)
    fmu_dir = fmu_dir.resolve()
    bar = _progress(study.name)
    progress = (lambda done, total: bar(done, total)) if bar else None
    where = args.scheduler or (f"{args.workers} local worker processes" if args.workers
                               else "one local worker process per core")
    print(f"sweep {study.name}: {len(study.runs)} runs on {'serial' if args.workers == 0 else where}")
    out = args.artifacts / "studies" / study.name
    with PartialTable(study, out) as partial:
        try:
            if args.workers == 0 and not args.scheduler:
                rows = run_serial(study, fmu_dir, progress, on_row=partial)
            else:
                rows = run_dask(study, fmu_dir, workers=args.workers, scheduler=args.scheduler,
                                security=security, connect_timeout=args.connect_timeout,
                                progress=progress, on_row=partial)
        except BaseException:
            if partial.rows:
                print(f"cstr-cosim: {partial.rows} finished runs kept in {partial.path}", file=sys.stderr)
            raise
    doc = write_outputs(study, rows, out)
    failed = sum(r["status"] == STATUS_FAILED for r in rows)
    infra = [r for r in rows if r["status"] == STATUS_INFRA]
    print(f"{doc['runs']} runs: {doc['runs'] - doc['failed']} ok, {failed} failed (the model's outcome), "
          f"{len(infra)} lost to infrastructure; wrote {out}/results.csv")
    print(f"wrote {write_report(args.artifacts)}")
    if infra:
        print(f"cstr-cosim: failed: {len(infra)} of {len(rows)} runs failed for infrastructure reasons "
              f"(first: run {infra[0]['run']}: {infra[0]['error']})", file=sys.stderr)
        return EXIT_FAILURE
    return 0


def cmd_bench(args):
    from cstr_cosim.bench import missed, run_bench, table
    if args.repeats < 1 or args.sweep_runs < 1:
        raise UsageError("--repeats and --sweep-runs must be >= 1")
    if args.memory_steps < 1000:
        raise UsageError(f"--memory-steps {args.memory_steps}: must be >= 1000 (the baseline run's steps)")
    doc = run_bench(args.artifacts, repeats=args.repeats, sweep_runs=args.sweep_runs,
                    memory_steps=args.memory_steps)
    print(table(doc))
    print(f"wrote {args.artifacts / 'bench' / 'bench.json'}")
    if args.check:
        misses = missed(doc)
        for line in misses:
            print(f"cstr-cosim: target missed: {line}", file=sys.stderr)
        return EXIT_FAILURE if misses else 0
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(prog="cstr-cosim", description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", type=Path, default=Path("artifacts"),
                        help="output folder (default: ./artifacts)")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("build", help="build every FMU and the closed-loop SSP").set_defaults(func=cmd_build)
    p = sub.add_parser("run", help="run cases (all when none is named)")
    p.add_argument("cases", nargs="*", metavar="CASE", help="a shipped case's name or a case file")
    p.set_defaults(func=cmd_run)
    sub.add_parser("list", help="the shipped cases").set_defaults(func=cmd_list)
    p = sub.add_parser("sweep", help="run a study's co-simulations on dask.distributed")
    p.add_argument("study", metavar="STUDY", help="a shipped study's name or a study file")
    p.add_argument("--workers", type=_non_negative_int, default=None,
                   help="local worker processes (default: one per core; 0: run serially here)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tls://HOST:8786 (its workers need only "
                        "the installed package: FMUs and cases travel with the work)")
    p.add_argument("--connect-timeout", type=_positive_seconds, default=5.0, metavar="SECONDS",
                   help="give up on an unreachable scheduler after this long (default 5)")
    p.add_argument("--tls-ca-file", default=None, metavar="PEM",
                   help="CA certificate of an existing TLS cluster (default: Dask's configuration)")
    p.add_argument("--tls-cert", default=None, metavar="PEM", help="client certificate for --scheduler")
    p.add_argument("--tls-key", default=None, metavar="PEM",
                   help="client key for --scheduler (when not inside --tls-cert)")
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("bench", help="benchmark the master against the FMI floor and simulate_ssp")
    p.add_argument("--repeats", type=int, default=5, help="repetitions (medians are reported)")
    p.add_argument("--sweep-runs", type=int, default=48, help="co-simulations per sweep batch")
    p.add_argument("--memory-steps", type=int, default=10**6, help="steps of the memory measurement")
    p.add_argument("--check", action="store_true", help="exit 1 when a target is missed, naming it")
    p.set_defaults(func=cmd_bench)
    args = parser.parse_args(argv)

    from cstr_cosim.cases import CaseError
    from cstr_cosim.cluster import ClusterUnavailable, SchedulerAddressError
    from cosim.errors import CosimError, SystemDescriptionError
    from cstr_sfl import ParameterError
    try:
        return args.func(args)
    except (CaseError, SystemDescriptionError, ParameterError, SchedulerAddressError, UsageError) as exc:
        print(f"cstr-cosim: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ClusterUnavailable as exc:
        print(f"cstr-cosim: failed: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except CosimError as exc:
        print(f"cstr-cosim: failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("\ncstr-cosim: interrupted; files of the cases already done are complete", file=sys.stderr)
        return EXIT_INTERRUPT


if __name__ == "__main__":
    sys.exit(main())
