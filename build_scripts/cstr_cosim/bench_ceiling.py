"""A program of ``cstr-cosim bench`` (:func:`cstr_cosim.bench.process_ceiling`), run in new
processes: ``python -m cstr_cosim.bench_ceiling FMU_DIR RUNS`` runs the mismatch study's first
``RUNS`` tasks serially (after one unmeasured run) and prints the runs per second."""

import sys
import time


def main(argv):
    from cstr_cosim.studies import load_study
    from cstr_cosim.study_tasks import prepare, run_task

    tasks, files = prepare(load_study("mismatch"), argv[0])
    batch = tasks[: int(argv[1])]
    run_task(batch[0], files)
    start = time.perf_counter()
    for task in batch:
        run_task(task, files)
    print(len(batch) / (time.perf_counter() - start))


if __name__ == "__main__":
    main(sys.argv[1:])
