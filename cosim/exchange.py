"""The compiled exchange of a schedule plan, and the generated fixed-step loop.

Every connected output has a fixed offset in a row of doubles. ``fmi2GetReal`` writes
straight into the row and ``fmi2SetReal`` reads from it, so in the fixed-step loop the
row *is* the recorded result: recording costs no copy. The loop itself is generated as
straight-line Python from the plan (like ``collections.namedtuple`` generates its class),
so that it makes the FMI calls of the plan and little else.
"""
import ctypes
import math

import numpy as np

from . import schedule
from .errors import AlgebraicLoopError
from .fmi import real_array, vr_array

DOUBLE = ctypes.sizeof(ctypes.c_double)


class Exchange:
    """A plan compiled to raw FMI calls on a row of doubles.

    Attributes
    ----------
    columns : list of str
        ``component.output`` of each row slot, in row order.
    ops : list of tuple
        ``("get"|"set", fn, handle, vrs, n, byte offset, instance, names)``,
        ``("copyset", fn, handle, vrs, n, stage, [(k, byte offset)], instance, names)`` or
        ``("loop", callable(row, t))``.
    """

    def __init__(self, plan, instances, resolved, loop_tolerance=1e-12, max_loop_iterations=100):
        self.instances = instances
        self.resolved = resolved
        self.loop_tolerance = loop_tolerance
        self.max_loop_iterations = max_loop_iterations
        self.slots = {}                 # (component, output) -> index in the row
        self.columns = []
        self.ops = []
        for op in plan:
            if isinstance(op, schedule.Get):
                self.ops.append(self._get(op.component, op.outputs))
            elif isinstance(op, schedule.Set):
                self.ops.append(self._set(op.component, op.inputs))
            else:
                self.ops.append(("loop", self._loop(op)))
        self.width = len(self.slots)
        self.scratch = np.zeros(max(self.width, 1))
        self.scratch_addr = self.scratch.ctypes.data

    def _slot(self, comp, out):
        key = (comp, out)
        if key not in self.slots:
            self.slots[key] = len(self.slots)
            self.columns.append(f"{comp}.{out}")
        return self.slots[key]

    def _get(self, comp, outputs):
        inst = self.instances[comp]
        rc = self.resolved.components[comp]
        idx = [self._slot(comp, o) for o in outputs]
        if idx != list(range(idx[0], idx[0] + len(idx))):
            raise RuntimeError(f"non-contiguous row slots for {comp}: {outputs}")  # by construction
        vrs = vr_array([rc.variables[o].valueReference for o in outputs])
        return ("get", inst.get_real, inst.handle, vrs, len(outputs), idx[0] * DOUBLE, inst,
                ", ".join(outputs))

    def _set(self, comp, inputs):
        inst = self.instances[comp]
        rc = self.resolved.components[comp]
        vrs = vr_array([rc.variables[i].valueReference for i, _ in inputs])
        idx = [self.slots[src] for _, src in inputs]
        names = ", ".join(i for i, _ in inputs)
        if idx == list(range(idx[0], idx[0] + len(idx))):      # zero copy: a contiguous run
            return ("set", inst.set_real, inst.handle, vrs, len(inputs), idx[0] * DOUBLE, inst, names)
        stage = real_array([0.0] * len(inputs))
        return ("copyset", inst.set_real, inst.handle, vrs, len(inputs), stage,
                [(k, i * DOUBLE) for k, i in enumerate(idx)], inst, names)

    def _loop(self, op):
        """Fixed-point iteration over a loop of direct feedthrough."""
        feeds = {}
        for a, b in self.resolved.connections:
            feeds.setdefault(b.component, []).append((b.name, (a.component, a.name)))
        gets = [self._get(comp, [out]) for comp, out in op.nodes]
        comps = list(dict.fromkeys(comp for comp, _ in op.nodes))
        sets = []
        for comp in comps:
            pending = [(i, src) for i, src in feeds.get(comp, ()) if src in self.slots]
            if pending:
                sets.append(self._set(comp, pending))
        offsets = [self.slots[n] for n in op.nodes]
        names = [f"{c}.{o}" for c, o in op.nodes]
        tol, max_it = self.loop_tolerance, self.max_loop_iterations

        def loop(row, t):
            view = (ctypes.c_double * (max(offsets) + 1)).from_address(row)
            for g in gets:
                run_op(g, row, t)
            previous = [view[i] for i in offsets]
            current, change = previous, math.inf
            for _ in range(max_it):
                for s in sets:
                    run_op(s, row, t)
                for g in gets:
                    run_op(g, row, t)
                current = [view[i] for i in offsets]
                change = max(abs(c - p) / (1.0 + abs(c)) for c, p in zip(current, previous))
                if not math.isfinite(change):
                    break
                if change <= tol:
                    return
                previous = current
            raise AlgebraicLoopError(
                "+".join(comps), "fixed-point iteration", 3, t, [],
                f"algebraic loop {' -> '.join(names)} did not converge in {max_it} iterations "
                f"(last relative change {change:.3g}, tolerance {tol:g}); values {current}")
        return loop

    def __call__(self, t, row=None):
        """Run the exchange at time t on ``row`` (an address; default the scratch row)."""
        row = self.scratch_addr if row is None else row
        for op in self.ops:
            run_op(op, row, t)

    def snapshot(self):
        return self.scratch[: self.width].tolist()


def run_op(op, row, t):
    kind = op[0]
    if kind == "loop":
        op[1](row, t)
        return
    if kind == "copyset":
        _, fn, handle, vrs, n, stage, sources, inst, names = op
        for k, off in sources:
            ctypes.memmove(ctypes.addressof(stage) + k * DOUBLE, row + off, DOUBLE)
        status = fn(handle, vrs, n, stage)
        if status > 1:
            inst.fail("fmi2SetReal", status, t, f"setting {names}")
        return
    _, fn, handle, vrs, n, off, inst, names = op
    status = fn(handle, vrs, n, row + off)
    if status > 1:
        inst.fail("fmi2GetReal" if kind == "get" else "fmi2SetReal", status, t,
                  f"{'reading' if kind == 'get' else 'setting'} {names}")


def generate_fixed_loop(exchange, instances):
    """Straight-line Python for the fixed-step loop of this exchange and these instances.

    The function ``loop(grid, n, h, every, times, base, row_bytes, flag, tick, progress,
    record_extra)`` runs steps 0..n-1; row r of the result starts at ``base + r*row_bytes``.
    """
    env = {"run_op": run_op}
    body = []
    for i, op in enumerate(exchange.ops):
        if op[0] in ("get", "set"):
            _, fn, handle, vrs, n, off, inst, names = op
            env.update({f"f{i}": fn, f"c{i}": handle, f"v{i}": vrs, f"op{i}": op})
            body.append(f"        if f{i}(c{i}, v{i}, {n}, row + {off}) > 1: run_op(op{i}, row, t)")
        else:
            env[f"op{i}"] = op
            body.append(f"        run_op(op{i}, row, t)")
    steps = []
    for j, inst in enumerate(instances.values()):
        env.update({f"d{j}": inst.do_step, f"s{j}": inst.handle, f"i{j}": inst})
        steps.append(f"        st = d{j}(s{j}, t, hk, 1)\n"
                     f"        if st > 1: i{j}.fail('fmi2DoStep', st, t, 'step size %r' % hk)")
    src = "\n".join([
        "def loop(grid, n, h, every, times, base, row_bytes, flag, tick, progress, record_extra):",
        "    r = 0",
        "    last = n - 1",
        "    for k in range(n):",
        "        t = grid[k]",
        "        row = base + r * row_bytes",
        *body,
        "        if k % every == 0:",
        "            if record_extra is not None: record_extra(r, t)",
        "            times.append(t)",
        "            r += 1",
        "        hk = h if k < last else grid[n] - t",
        *steps,
        "        if flag[0]: raise KeyboardInterrupt('interrupted at t = %r' % t)",
        "        if tick and k % tick == 0: progress(t, grid[n])",
        "    return r",
    ])
    exec(compile(src, "<cosim fixed-step loop>", "exec"), env)
    return env["loop"]
