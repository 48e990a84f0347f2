"""A program of ``cstr-cosim bench`` (:func:`cstr_cosim.bench.run_all_over_cosim`), run in a new
process: ``python -m cstr_cosim.bench_cosim_only FMU_DIR`` co-simulates every run of every
shipped case with the FMUs of ``FMU_DIR`` and nothing else, and prints the steps taken."""

import sys
from pathlib import Path


def main(argv):
    from cstr_cosim.cases import list_cases, load_case
    from cstr_cosim.case_run import simulate_run
    from cstr_cosim.fmu_sets import case_fmus

    steps = 0
    for name in list_cases():
        case = load_case(name)
        for plant, controller in case.runs().values():
            res = simulate_run(case, case_fmus(case, Path(argv[0]), controller["law"]), plant, controller)
            steps += res.stats["steps"]
    print(steps)


if __name__ == "__main__":
    main(sys.argv[1:])
