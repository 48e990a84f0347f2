"""The bench's runs on workers (issue 30 item 2): four closed CSTR loops (8 FMUs, the Reactor's
integrator at rtol 1e-10, h = 0.05, 200 time units, Jacobi) on 1 and on 2 workers, interleaved -
as four connected groups (whole groups in each process) and chained into one group (split over
the processes, the exchange through shared memory); the rows must be equal bit for bit or the
figures are refused."""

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


def chained_loops(system, params, n=LOOPS):
    """:func:`four_loops` made one connected group: loop i+1's reference is loop i's w2 (a
    cascade), so that the group must be split over processes to run on two."""
    loops, p = four_loops(system, params, n)
    conns = loops.connections + [cosim.Connection(f"reactor{i}.w2", f"controller{i + 1}.w2d") for i in range(n - 1)]
    return replace(loops, connections=conns), p


def _timed(system, params, repeats):
    """``{workers: (loop seconds, whole seconds)}`` medians on 1 and 2 workers, interleaved;
    the rows of every run must be the same."""
    runs = {1: [], 2: []}
    for _ in range(repeats):
        for w in (1, 2):
            runs[w].append(cosim.simulate(system, parameters=params, method="jacobi", workers=w))
    if any(r.values.tobytes() != runs[1][0].values.tobytes() for r in runs[1] + runs[2]):
        raise RuntimeError("the runs on 2 workers give other rows than on 1")
    med = statistics.median
    return {
        w: (med(r.stats["loop_time"] for r in rs), med(r.stats["wall_time"] for r in rs)) for w, rs in runs.items()
    }, runs


def split_figures(system, params, repeats):
    """The chained loops (one group) split over 2 workers: the speed-up of the stepping and the
    hand-over per macro step (the time on 2 over a perfect half of 1's), from which follows the
    cost of a macro step from which splitting pays (twice the hand-over)."""
    chained, p = chained_loops(system, params)
    times, runs = _timed(chained, p, repeats)
    steps = runs[1][0].stats["steps"]
    if runs[2][0].stats.get("workers") != 2:
        raise RuntimeError("the chained loops did not split over 2 workers")
    hand_over = (times[2][0] - times[1][0] / 2) / steps
    return {
        "speedup": times[1][0] / times[2][0],
        "step_1_s": times[1][0] / steps,
        "step_2_s": times[2][0] / steps,
        "hand_over_per_step_s": hand_over,
        "pays_from_step_s": 2 * hand_over,
    }


def workers_figures(system, params, repeats):
    """Stepping and whole-run times on 1 and 2 workers (medians of ``repeats``, interleaved) and
    what follows from them: the speed-up of the stepping (the target's), of the whole run, the
    hand-over per FMU step, the start of a worker and the run length from which 2 workers pay."""
    loops, p = four_loops(system, params)
    times, runs = _timed(loops, p, repeats)
    loop = {w: t[0] for w, t in times.items()}
    whole = {w: t[1] for w, t in times.items()}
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
        "split": split_figures(system, params, repeats),
    }
