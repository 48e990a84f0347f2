"""A program of ``cstr-cosim bench`` (:func:`cstr_cosim.bench.memory_peaks`), run in a new
process: ``python -m cstr_cosim.bench_memory FMU_DIR STEPS OUTPUT_FILE|- OUTPUT_INTERVAL|-``
runs the closed loop for ``STEPS`` steps of 1 ms and prints the result's rows, its columns and
the process's peak resident memory in bytes."""

import resource
import sys


def peak_rss():
    # VmHWM belongs to this program's memory map (ru_maxrss would carry the parent's over exec)
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def main(argv):
    import cosim
    from cstr_cosim.fmu_build.closed_loop import closed_loop_system

    n, out = int(argv[1]), (None if argv[2] == "-" else argv[2])
    every = None if argv[3] == "-" else float(argv[3])
    res = cosim.simulate(
        closed_loop_system(argv[0], stop_time=n * 1e-3, step_size=1e-3), output_file=out, output_interval=every
    )
    print(len(res), len(res.columns), peak_rss())


if __name__ == "__main__":
    main(sys.argv[1:])
