"""The bench's runs on workers (issue 30 item 2): four closed CSTR loops (8 FMUs, the Reactor's
integrator at rtol 1e-10, h = 0.05, 200 time units, Jacobi) on 1 and on 2 workers, interleaved;
the rows must be equal bit for bit or the figures are refused."""

import statistics
from dataclasses import replace

import cosim

LOOPS = 4
STOP_TIME = 200.0
STEP_SIZE = 0.05
REACTOR_RTOL = 1e-10


def four_loops(system, params, n=LOOPS):
    """``n`` copies of the closed loop ``system`` (components ``reactor0``, ``controller0``, ...)
    with the start values ``params`` of each and the Reactor at :data:`REACTOR_RTOL`."""
    comps, conns, p = [], [], {}
    for i in range(n):

        def named(path, i=i):
            return path.replace(".", f"{i}.", 1)

        comps += [replace(c, name=f"{c.name}{i}") for c in system.components]
        conns += [replace(c, start=named(c.start), end=named(c.end)) for c in system.connections]
        p.update({named(k): v for k, v in params.items()})
        p[f"reactor{i}.rtol"] = REACTOR_RTOL
    return cosim.System(comps, conns, stop_time=STOP_TIME, step_size=STEP_SIZE), p


def workers_figures(system, params, repeats):
    """Stepping and whole-run times on 1 and 2 workers (medians of ``repeats``, interleaved) and
    what follows from them: the speed-up of the stepping (the target's), of the whole run, the
    hand-over per FMU step, the start of a worker and the run length from which 2 workers pay."""
    loops, p = four_loops(system, params)
    runs = {1: [], 2: []}
    for _ in range(repeats):
        for w in (1, 2):
            res = cosim.simulate(loops, parameters=p, method="jacobi", workers=w)
            runs[w].append(res)
    if any(r.values.tobytes() != runs[1][0].values.tobytes() for r in runs[1] + runs[2]):
        raise RuntimeError("the runs on 2 workers give other rows than on 1")
    med = statistics.median
    loop = {w: med(r.stats["loop_time"] for r in runs[w]) for w in runs}
    whole = {w: med(r.stats["wall_time"] for r in runs[w]) for w in runs}
    steps = runs[1][0].stats["steps"]
    fmus = len(loops.components)
    start = (whole[2] - loop[2]) - (whole[1] - loop[1])  # what 2 workers add outside the stepping
    saved = (loop[1] - loop[2]) / steps  # per macro step
    return {
        "fmus": fmus,
        "steps": steps,
        "loop_1_s": loop[1],
        "loop_2_s": loop[2],
        "whole_1_s": whole[1],
        "whole_2_s": whole[2],
        "speedup": loop[1] / loop[2],
        "whole_speedup": whole[1] / whole[2],
        "step_1_s": loop[1] / steps,
        # the stepping's time on 2 workers over a perfect half of 1's, per FMU step of a worker
        "hand_over_per_fmu_step_s": (loop[2] - loop[1] / 2) / (steps * fmus / 2),
        "start_s": start,
        "pays_from_steps": max(0.0, start) / saved if saved > 0 else None,
    }
