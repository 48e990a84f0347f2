"""How a run with ``workers=N`` is split (issue 30 item 1): into partitions of whole connected
groups, each a system of its own.

Components joined by a connection (directly or through others) form a connected group: within
a communication step nothing flows between two groups, so each group's FMUs see the same calls
with the same values whether the groups are stepped one after another in this process or at the
same time in other processes - the rows are those of the serial run bit for bit, for either
method and any algebraic loop. The groups are dealt to at most N partitions (the largest group
first, each to the partition with the fewest components); the first partition runs in this
process, each other one in a worker process of its own (:mod:`cosim.parallel`). What keeps
components together besides connections: all Model Exchange components (one ODE, one solver),
and, when an FMU may return early, every component (an early return brings every component to
its time). A run gets fewer partitions than asked when it has fewer groups; why is said in
:attr:`Partitioning.reason` (and the result's message)."""

import os
from dataclasses import dataclass, replace

import numpy as np

from . import schedule
from .inputs import resolve_column
from .system import split_path


@dataclass(frozen=True)
class Partitioning:
    """``parts``: the component names of each partition, in the system's order (the first one
    runs in this process); ``asked``: the workers asked for; ``reason``: why fewer partitions
    than asked ("" when as many)."""

    parts: tuple
    asked: int
    reason: str = ""
    split: bool = False  # a connected group over several processes (cosim.lockstep)


def connected_groups(resolved, early_return=False):
    """The components' groups (lists of names, in the system's order, the groups in the order of
    their first component) that must run in one process: joined by connections, all Model
    Exchange components, every component when ``early_return`` (an FMU that may return early)."""
    names = list(resolved.components)
    root = {n: n for n in names}

    def find(n):
        while root[n] != n:
            root[n] = root[root[n]]
            n = root[n]
        return n

    def join(a, b):
        ra, rb = find(a), find(b)
        if ra != rb:
            root[max(ra, rb, key=names.index)] = min(ra, rb, key=names.index)

    for a, b in resolved.connections:
        join(a.component, b.component)
    tied = [n for n, rc in resolved.components.items() if rc.implementation == "ModelExchange"]
    if early_return:
        tied = names
    for n in tied[1:]:
        join(tied[0], n)
    groups = {}
    for n in names:
        groups.setdefault(find(n), []).append(n)
    return list(groups.values())


def partition(resolved, workers, early_return=False, unsplittable=""):
    """The :class:`Partitioning` of a system for ``workers`` (see the module's docstring): whole
    connected groups when there are as many as workers (nothing crosses between processes within
    a run), else - unless ``unsplittable`` says why not - the components in about equal
    contiguous parts, each algebraic loop in one (``split``: a lockstep run, cosim.lockstep)."""
    groups = connected_groups(resolved, early_return)
    if len(groups) < workers and not unsplittable:
        return _split(resolved, workers)
    k = min(workers, len(groups))
    bins = [[] for _ in range(k)]
    for g in sorted(groups, key=len, reverse=True):  # (sorted is stable: ties in the system's order)
        min(bins, key=len).extend(g)
    order = list(resolved.components)
    parts = tuple(tuple(sorted(b, key=order.index)) for b in bins)
    parts = tuple(sorted(parts, key=lambda p: order.index(p[0])))
    reason = ""
    if k < workers:
        if early_return and len(resolved.components) > 1:
            why = "an FMU that may return early brings every component to its time: they run in one process"
        else:
            plural = "s" * (len(groups) != 1)
            why = f"the system has {len(groups)} connected group{plural} and {unsplittable}"
        reason = f"{workers} workers asked, {k} used: {why}"
    return Partitioning(parts, workers, reason)


def _split(resolved, workers):
    """The components in ``workers`` contiguous parts of about equal size (fewer when there are
    fewer), the components of each algebraic loop kept together."""
    names = list(resolved.components)
    tied = {n: i for i, n in enumerate(names)}
    for loop in schedule.algebraic_loops(resolved):
        members = sorted({split_path(node, "loop", names)[0] for node in loop}, key=names.index)
        for n in members:
            tied[n] = tied[members[0]]
    units = []
    for n in names:  # each unit where its first component is
        for u in units:
            if tied[u[0]] == tied[n]:
                u.append(n)
                break
        else:
            units.append([n])
    k = min(workers, len(units))
    parts, left = [], list(units)
    for i in range(k):
        share = sum(map(len, left)) / (k - i)
        part = [left.pop(0)]
        while left and len(left) > k - i - 1 and sum(map(len, part)) + len(left[0]) / 2 <= share:
            part.append(left.pop(0))
        parts.append(tuple(c for u in part for c in u))
    plural = "s" * (k != 1)
    reason = (
        ""
        if k == workers
        else (
            f"{workers} workers asked, {k} used: the system splits into {k} part{plural} "
            "(an algebraic loop's components stay together)"
        )
    )
    return Partitioning(tuple(parts), workers, reason, split=True)


def unsplittable(resolved, variable_step, early_return):
    """Why a connected group of this run cannot be split over processes ("" when it can)."""
    if not hasattr(os, "memfd_create"):
        return "a group is split over workers only on Linux (its shared memory is a memfd)"
    if variable_step:
        return "a group is split over workers only in fixed-step runs"
    if early_return:
        return "a group is not split over workers when an FMU may return early"
    if any(rc.implementation == "ModelExchange" for rc in resolved.components.values()):
        return "a group is not split over workers with Model Exchange components (one ODE, one process)"
    if any(resolved.components[a.component].row_type(a.name) == "String" for a, _ in resolved.connections):
        return "a group is not split over workers with String connections"
    return ""


def sub_system(system, names):
    """The system of the components ``names`` and the connections among them (the rest as it
    is: experiment, units, the archive limits); its files stay the whole system's to clean up."""
    keep = set(names)
    comps = [c.name for c in system.components]
    return replace(
        system,
        components=[c for c in system.components if c.name in keep],
        connections=[c for c in system.connections if split_path(c.start, "connection", comps)[0] in keep],
        _cleanup=None,
    )


def sub_run(run, sim, resolved, names):
    """The run settings of a partition: the experiment as resolved for the whole system, the
    start values, recorded variables and input columns of its components, one worker."""
    keep = set(names)
    comps = list(resolved.components)

    def mine(path):
        return split_path(path, "path", comps)[0] in keep

    parameters = {k: v for k, v in (run.parameters or {}).items() if mine(k)}
    signals = run.input
    if signals is not None:
        time, *columns = signals.dtype.names
        columns = [c for c in columns if resolve_column(resolved, c)[0] in keep]
        signals = _fields(signals, [time, *columns]) if columns else None
    return replace(
        run,
        start_time=sim.start_time,
        stop_time=sim.stop_time,
        step_size=sim.step_size,
        parameters=parameters or None,
        record=tuple(r for r in run.record if mine(r)),
        input=signals,
        workers=1,
        worker_kind="process",
    )


def _fields(signals, names):
    out = np.empty(len(signals), dtype=[(n, signals.dtype[n]) for n in names])
    for n in names:
        out[n] = signals[n]
    return out


def serial_columns(resolved, method):
    """The result's columns as the serial run orders them: the exchange's slots in the order its
    plan reads them (:class:`cosim.exchange.Exchange`), then the recorded variables."""
    plan = schedule.gauss_seidel_plan(resolved) if method == "gauss-seidel" else schedule.jacobi_plan(resolved)
    columns = []
    for op in plan:
        if isinstance(op, schedule.Get):
            columns.extend(f"{op.component}.{o}" for o in op.outputs)
        elif isinstance(op, schedule.Loop):
            comps = dict.fromkeys(c for c, _ in op.nodes)
            columns.extend(f"{c}.{o}" for c0 in comps for c, o in op.nodes if c == c0)
    columns = list(dict.fromkeys(columns))
    for rv in resolved.record:
        columns.extend(rv.columns if getattr(rv, "shape", ()) else [rv.path])
    return columns
