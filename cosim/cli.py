"""``cstr-cosim``: build the FMUs, run the case studies, list them (and, later, sweeps and
benchmarks). Also ``python -m cosim``."""
import argparse
import sys
from pathlib import Path

EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPT = 1, 2, 130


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
    from cosim.cstr.runner import ensure_built
    ensure_built(args.artifacts, force=True)
    return 0


def cmd_list(args):
    from cosim.cstr.cases import list_cases, load_case
    from cosim.cstr.studies import list_studies, load_study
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
    from cosim.cstr.cases import list_cases, load_case
    from cosim.cstr.report import write_report
    from cosim.cstr.runner import run_case
    names = args.cases or list(list_cases())
    cases = [load_case(n) for n in names]           # every case file is checked first
    docs = []
    for case in cases:
        print(f"running {case.name}: {case.description}")
        docs.append(run_case(case, args.artifacts, progress=_progress(case.name)))
    _summary(docs)
    print(f"wrote {write_report(args.artifacts)}")
    return 0


def cmd_sweep(args):
    from cosim.cstr.report import write_report
    from cosim.cstr.runner import ensure_built
    from cosim.cstr.studies import load_study, run_dask, run_serial, write_outputs
    study = load_study(args.study)
    fmu_dir, _ = ensure_built(args.artifacts)
    fmu_dir = fmu_dir.resolve()
    bar = _progress(study.name)
    progress = (lambda done, total: bar(done, total)) if bar else None
    where = args.scheduler or (f"{args.workers} local worker processes" if args.workers
                               else "one local worker process per core")
    print(f"sweep {study.name}: {len(study.runs)} runs on {'serial' if args.workers == 0 else where}")
    if args.workers == 0 and not args.scheduler:
        rows = run_serial(study, fmu_dir, progress)
    else:
        rows = run_dask(study, fmu_dir, workers=args.workers, scheduler=args.scheduler,
                        progress=progress)
    out = args.artifacts / "studies" / study.name
    doc = write_outputs(study, rows, out)
    print(f"{doc['runs']} runs, {doc['failed']} failed; wrote {out}/results.csv")
    print(f"wrote {write_report(args.artifacts)}")
    return 0


def cmd_bench(args):
    from cosim.cstr.bench import run_bench, table
    doc = run_bench(args.artifacts, repeats=args.repeats, sweep_runs=args.sweep_runs)
    print(table(doc))
    print(f"wrote {args.artifacts / 'bench' / 'bench.json'}")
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
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core; 0: run serially here)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("bench", help="benchmark the master against the FMI floor and simulate_ssp")
    p.add_argument("--repeats", type=int, default=5, help="repetitions (medians are reported)")
    p.add_argument("--sweep-runs", type=int, default=48, help="co-simulations per sweep batch")
    p.set_defaults(func=cmd_bench)
    args = parser.parse_args(argv)

    from cosim.cstr.cases import CaseError
    from cosim.errors import CosimError, SystemDescriptionError
    from cstr_sfl import ParameterError
    try:
        return args.func(args)
    except (CaseError, SystemDescriptionError, ParameterError) as exc:
        print(f"cstr-cosim: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except CosimError as exc:
        print(f"cstr-cosim: failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("\ncstr-cosim: interrupted; files of the cases already done are complete", file=sys.stderr)
        return EXIT_INTERRUPT


if __name__ == "__main__":
    sys.exit(main())
