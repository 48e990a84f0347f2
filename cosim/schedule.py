"""Scheduling of the exchange at a communication point, from the dependency graph.

Nodes are the connected outputs. An edge ``A.o -> B.p`` exists when ``A.o`` feeds an input
of ``B`` on which ``B.p`` depends (ModelStructure ``dependencies``): ``B.p`` must be read
after that input is set. Gauss-Seidel visits the nodes in topological order, so every
direct-feedthrough output is computed from inputs of the same instant; a strongly
connected component of more than one node (or a self-loop) is an algebraic loop, solved by
fixed-point iteration. Jacobi reads every output first and sets every input after, so a
feedthrough path lags by one step, as in many masters.
"""

import math
from dataclasses import dataclass

METHODS = ("gauss-seidel", "jacobi")  # the coupling schemes: sequential, parallel


@dataclass
class Get:
    component: str
    outputs: list  # output names read by one fmi2GetReal


@dataclass
class Set:
    component: str
    inputs: list  # [(input name, (source component, source output))]


@dataclass
class Loop:
    nodes: list  # [(component, output)] of one strongly connected component


def dependency_graph(resolved):
    """``(nodes, edges)``: connected outputs and the must-precede relation between them."""
    nodes = []
    for a, _ in resolved.connections:
        if (a.component, a.name) not in nodes:
            nodes.append((a.component, a.name))
    node_set = set(nodes)
    edges = {n: set() for n in nodes}
    for a, b in resolved.connections:
        deps = resolved.components[b.component].outputs
        for out, inputs in deps.items():
            if b.name in inputs and (b.component, out) in node_set:
                edges[(a.component, a.name)].add((b.component, out))
    return nodes, edges


def strongly_connected(nodes, edges):
    """Tarjan's algorithm; returns the components as lists, each in ``nodes`` order."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v], key=nodes.index):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp, key=nodes.index))

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def topological_groups(nodes, edges):
    """Strongly connected components in dependency order (Kahn), keeping one component's
    nodes together where the order allows, so that they are read by one call."""
    sccs = strongly_connected(nodes, edges)
    owner = {n: i for i, scc in enumerate(sccs) for n in scc}
    succ = {i: set() for i in range(len(sccs))}
    indeg = {i: 0 for i in range(len(sccs))}
    for v, ws in edges.items():
        for w in ws:
            a, b = owner[v], owner[w]
            if a != b and b not in succ[a]:
                succ[a].add(b)
                indeg[b] += 1
    first = {i: min(nodes.index(n) for n in scc) for i, scc in enumerate(sccs)}
    ready = [i for i in indeg if indeg[i] == 0]
    order, last_comp = [], None
    while ready:
        same = [i for i in ready if sccs[i][0][0] == last_comp]
        pick = min(same or ready, key=first.get)
        ready.remove(pick)
        order.append(sccs[pick])
        last_comp = sccs[pick][-1][0]
        for j in succ[pick]:
            indeg[j] -= 1
            if indeg[j] == 0:
                ready.append(j)
    return order


def is_loop(scc, edges):
    return len(scc) > 1 or scc[0] in edges[scc[0]]


def gauss_seidel_plan(resolved):
    """The ordered exchange operations for Gauss-Seidel."""
    nodes, edges = dependency_graph(resolved)
    feeds = {}  # component -> [(input, (src comp, src out))]
    for a, b in resolved.connections:
        feeds.setdefault(b.component, []).append((b.name, (a.component, a.name)))
    evaluated, done_inputs, ops = set(), set(), []

    def emit_sets(comp):
        pending = [(i, src) for i, src in feeds.get(comp, ()) if (comp, i) not in done_inputs and src in evaluated]
        if pending:
            ops.append(Set(comp, pending))
            done_inputs.update((comp, i) for i, _ in pending)
        return bool(pending)

    for scc in topological_groups(nodes, edges):
        if is_loop(scc, edges):
            ops.append(Loop(list(scc)))
            evaluated.update(scc)
            continue
        comp, out = scc[0]
        set_now = emit_sets(comp)
        if ops and not set_now and isinstance(ops[-1], Get) and ops[-1].component == comp:
            ops[-1].outputs.append(out)
        else:
            ops.append(Get(comp, [out]))
        evaluated.add((comp, out))
    for comp in resolved.components:
        emit_sets(comp)
    return ops


def jacobi_plan(resolved):
    """Read every connected output, then set every connected input."""
    gets, sets = {}, {}
    for a, b in resolved.connections:
        outs = gets.setdefault(a.component, [])
        if a.name not in outs:
            outs.append(a.name)
        sets.setdefault(b.component, []).append((b.name, (a.component, a.name)))
    return [Get(c, o) for c, o in gets.items()] + [Set(c, i) for c, i in sets.items()]


def algebraic_loops(resolved):
    """The algebraic loops of a system, as lists of ``component.output`` names."""
    nodes, edges = dependency_graph(resolved)
    return [[f"{c}.{o}" for c, o in scc] for scc in strongly_connected(nodes, edges) if is_loop(scc, edges)]


def grid_steps(start_time, stop_time, step_size):
    """The number of communication steps of :func:`time_grid`, without building it."""
    ratio = (stop_time - start_time) / step_size
    if not math.isfinite(ratio):
        return math.inf
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        n = math.ceil(ratio)
    return n


def time_grid(start_time: float, stop_time: float, step_size: float) -> list[float]:
    """The communication points ``t_n = t0 + n*h``; the last one is exactly the stop time.

    When ``(stop - t0)/h`` is an integer up to 1e-9 relative, every step has size h (the
    last point is set to the stop time, not accumulated); otherwise the last step is shorter.
    """
    n = grid_steps(start_time, stop_time, step_size)
    grid = [start_time + k * step_size for k in range(n)]
    grid.append(stop_time)
    return grid
