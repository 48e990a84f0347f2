"""The compiled exchange of a schedule plan, and the generated fixed-step loop.

Every connected output has a fixed offset in a row of doubles. ``fmi2GetReal`` writes
straight into the row and ``fmi2SetReal`` reads from it, so in the fixed-step loop the
row *is* the recorded result: recording costs no copy. Integer, Enumeration and Boolean
values live in the same row as doubles (exact for 32-bit integers) and go through a typed
buffer; String values live in ``Exchange.strings`` (their row slot holds 0). A connection
with a transformation (a linear map after unit conversion, or a value table) or of another
type than Real is its own op; plain Real connections keep the zero-copy path. The loop itself is generated as
straight-line Python from the plan (like ``collections.namedtuple`` generates its class),
so that it makes the FMI calls of the plan and little else.
"""
import ctypes
import math

import numpy as np

from . import schedule
from .errors import AlgebraicLoopError, CosimError
from .fmi import real_array, vr_array
from .fmitypes import BIT_TYPES, is_finite_type

DOUBLE = ctypes.sizeof(ctypes.c_double)
INT_TYPES = ("Integer", "Enumeration", "Boolean")
ZERO_COPY = ("Real", "Float64")         # row types read and written straight into the row
_BIT_CTYPES = {"Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64}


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
        self.types = []                 # FMI type of each row slot
        self.loop_stats = {"loop_solves": 0, "loop_sweeps": 0, "loop_sweeps_max": 0}
        self.strings = {}               # slot -> str, for String outputs
        self.ops = []
        for op in plan:
            if isinstance(op, schedule.Get):
                self.ops.extend(self._get(op.component, op.outputs))
            elif isinstance(op, schedule.Set):
                self.ops.extend(self._set(op.component, op.inputs))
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
            self.types.append(self.resolved.components[comp].row_type(out))
        return self.slots[key]

    def _get(self, comp, outputs):
        """The ops reading ``outputs`` of ``comp``: one per run of one type."""
        rc = self.resolved.components[comp]
        ops, run = [], []
        for o in outputs:
            if run and rc.row_type(o) != rc.row_type(run[0]):
                ops.append(self._get_run(comp, run))
                run = []
            run.append(o)
        ops.append(self._get_run(comp, run))
        return ops

    def _get_run(self, comp, outputs):
        inst = self.instances[comp]
        rc = self.resolved.components[comp]
        typ = rc.row_type(outputs[0])
        idx = [self._slot(comp, o) for o in outputs]
        if idx != list(range(idx[0], idx[0] + len(idx))):
            raise RuntimeError(f"non-contiguous row slots for {comp}: {outputs}")  # by construction
        vrs = vr_array([rc.variables[o].valueReference for o in outputs])
        names = ", ".join(outputs)
        if typ in ZERO_COPY:
            return ("get", inst.get_real, inst.handle, vrs, len(outputs), idx[0] * DOUBLE, inst, names)
        if typ == "String":
            return ("sget", inst, [rc.variables[o] for o in outputs], idx, self.strings, names)
        fn, ctype, function = inst.typed_raw(typ, "get")
        buf = (ctype * len(outputs))()
        return ("tget", fn, inst.handle, vrs, len(outputs), buf, idx[0] * DOUBLE, inst, names,
                function, typ in BIT_TYPES)

    def _set(self, comp, inputs):
        """The ops setting ``inputs`` of ``comp``: plain Real inputs in one call (zero copy when
        their sources are contiguous in the row), every other input in its own op."""
        inst = self.instances[comp]
        rc = self.resolved.components[comp]
        transforms = self.resolved.transforms
        plain = [(i, s) for i, s in inputs
                 if rc.row_type(i) in ZERO_COPY and (comp, i) not in transforms]
        ops = []
        if plain:
            vrs = vr_array([rc.variables[i].valueReference for i, _ in plain])
            idx = [self.slots[src] for _, src in plain]
            names = ", ".join(i for i, _ in plain)
            if idx == list(range(idx[0], idx[0] + len(idx))):      # zero copy: a contiguous run
                ops.append(("set", inst.set_real, inst.handle, vrs, len(plain), idx[0] * DOUBLE, inst, names))
            else:
                stage = real_array([0.0] * len(plain))
                ops.append(("copyset", inst.set_real, inst.handle, vrs, len(plain), stage,
                            [(k, i * DOUBLE) for k, i in enumerate(idx)], inst, names))
        for i, src in inputs:
            if (i, src) in plain:
                continue
            var = rc.variables[i]
            op = transforms.get((comp, i))
            label = f"{src[0]}.{src[1]} -> {comp}.{i}"
            slot = self.slots[src]
            typ = rc.row_type(i)
            if typ == "String":
                ops.append(("sset", inst, var, slot, self.strings, label))
                continue
            if typ == "Real":
                fn, ctype, function = inst.set_real, ctypes.c_double, "fmi2SetReal"
            else:
                fn, ctype, function = inst.typed_raw(typ, "set")
            ops.append(("xset", fn, inst.handle, vr_array([var.valueReference]), ctype(), slot * DOUBLE,
                        op, inst, label, typ, function))
        return ops

    def _loop(self, op):
        """A loop of direct feedthrough, solved by Gauss-Seidel fixed-point sweeps: each
        component's inputs are set from the freshest values, then its outputs read, in the
        loop's order. Warm start: the first reading uses the inputs the FMUs still hold from
        the previous communication point. Sweeps are counted in ``loop_stats``."""
        feeds = {}
        for a, b in self.resolved.connections:
            feeds.setdefault(b.component, []).append((b.name, (a.component, a.name)))
        comps = list(dict.fromkeys(comp for comp, _ in op.nodes))
        gets_of = {c: [g for comp, out in op.nodes if comp == c for g in self._get(comp, [out])] for c in comps}
        gets = [g for c in comps for g in gets_of[c]]
        sweep = []
        for comp in comps:
            pending = [(i, src) for i, src in feeds.get(comp, ()) if src in self.slots]
            sweep += (self._set(comp, pending) if pending else []) + gets_of[comp]
        offsets = [self.slots[n] for n in op.nodes]
        bits = [self.types[i] in BIT_TYPES for i in offsets]     # compared as integers, exactly
        names = [f"{c}.{o}" for c, o in op.nodes]
        tol, max_it = self.loop_tolerance, self.max_loop_iterations
        stats = self.loop_stats

        def loop(row, t):
            view = (ctypes.c_double * (max(offsets) + 1)).from_address(row)
            ints = (ctypes.c_int64 * (max(offsets) + 1)).from_address(row)

            def read():                               # Int64/UInt64 slots: their bits, as ints
                return [ints[i] if b else view[i] for i, b in zip(offsets, bits)]

            for g in gets:                            # warm start
                run_op(g, row, t)
            previous = read()
            current, change = previous, math.inf
            for it in range(1, max_it + 1):
                for o in sweep:
                    run_op(o, row, t)
                current = read()
                change = max((abs(c - p) / (1.0 + abs(c)) for c, p, b in zip(current, previous, bits)
                              if not b), default=0.0)
                if not math.isfinite(change):
                    break
                if any(b and c != p for c, p, b in zip(current, previous, bits)):
                    change = math.inf                 # an integer has converged when unchanged
                if change <= tol:
                    stats["loop_solves"] += 1
                    stats["loop_sweeps"] += it
                    if it > stats["loop_sweeps_max"]:
                        stats["loop_sweeps_max"] = it
                    return
                previous = current
            raise AlgebraicLoopError(
                "+".join(comps), "fixed-point iteration", 3, t, [],
                f"algebraic loop {' -> '.join(names)} did not converge in {max_it} Gauss-Seidel sweeps "
                f"(last relative change {change:.3g}, tolerance {tol:g}); values {current}")
        return loop

    def __call__(self, t, row=None):
        """Run the exchange at time t on ``row`` (an address; default the scratch row)."""
        row = self.scratch_addr if row is None else row
        for op in self.ops:
            run_op(op, row, t)

    def final(self, t, row, skip):
        """The exchange at the time an FMU ended the simulation (the last row): every op but
        those setting inputs of the instance ``skip``. False, and nothing done, when the plan
        has an algebraic loop."""
        if any(op[0] == "loop" for op in self.ops):
            return False
        for op in self.ops:
            target = op[1] if op[0] == "sset" else op[6] if op[0] == "set" else \
                op[7] if op[0] in ("copyset", "xset") else None
            if target is not skip:
                run_op(op, row, t)
        return True

    def snapshot(self):
        return self.scratch[: self.width].tolist()


def run_op(op, row, t):
    kind = op[0]
    if kind == "loop":
        op[1](row, t)
        return
    if kind in ("tget", "xset", "sget", "sset"):
        _typed_op(op, row, t)
        return
    if kind == "copyset":
        _, fn, handle, vrs, n, stage, sources, inst, names = op
        for k, off in sources:
            ctypes.memmove(ctypes.addressof(stage) + k * DOUBLE, row + off, DOUBLE)
        status = fn(handle, vrs, n, stage, n) if inst.fmi3 else fn(handle, vrs, n, stage)
        if status > 1:
            inst.fail("fmi3SetFloat64" if inst.fmi3 else "fmi2SetReal", status, t, f"setting {names}")
        return
    _, fn, handle, vrs, n, off, inst, names = op
    status = fn(handle, vrs, n, row + off, n) if inst.fmi3 else fn(handle, vrs, n, row + off)
    if status > 1:
        if inst.fmi3:
            function = "fmi3GetFloat64" if kind == "get" else "fmi3SetFloat64"
        else:
            function = "fmi2GetReal" if kind == "get" else "fmi2SetReal"
        inst.fail(function, status, t, f"{'reading' if kind == 'get' else 'setting'} {names}")


def generate_fixed_loop(exchange, instances, check_finite=True):
    """Straight-line Python for the fixed-step loop of this exchange and these instances.

    The function ``loop(t0, t1, k0, m, n, h, every, base, row_bytes, flag, tick, progress,
    record_extra, block, nonfinite, count, done)`` runs steps k0..m-1 of the n steps of the grid
    ``t_k = t0 + k*h`` (never accumulated, no list of times; ``t_n`` is t1 exactly and the last
    step ends there): the fmi2DoStep from ``t_k``, then the exchange at ``t_{k+1}`` into the
    next row; the row is kept (its time written, ``count[0]`` advanced) when ``k+1`` is a
    multiple of ``every`` or ``k+1 == n``, else the next exchange overwrites it. Row r of the
    result starts at ``base + r*row_bytes`` with its time, its values follow; ``block`` is a
    ctypes double array over all rows. ``done[0]`` is the number of steps whose fmi2DoStep
    returned (set when the loop ends, also on an exception). With ``check_finite`` every step
    sums the exchanged values of its row (a few ctypes reads) and calls ``nonfinite(r, t)``
    when the sum is not finite. Returns the number of rows kept.
    """
    env = {"run_op": run_op}
    body = []
    for i, op in enumerate(exchange.ops):
        if op[0] in ("get", "set"):
            _, fn, handle, vrs, n, off, inst, names = op
            env.update({f"f{i}": fn, f"c{i}": handle, f"v{i}": vrs, f"op{i}": op})
            nvalues = f", {n}" if inst.fmi3 else ""        # fmi3Get/SetFloat64 take nValues too
            body.append(f"            if f{i}(c{i}, v{i}, {n}, row + {off}{nvalues}) > 1: run_op(op{i}, row, t)")
        else:
            env[f"op{i}"] = op
            body.append(f"            run_op(op{i}, row, t)")
    numeric = [j for j, typ in enumerate(exchange.types) if is_finite_type(typ)]   # integers: always finite
    if check_finite and numeric:
        terms = " + ".join(f"block[o + {j + 1}]" for j in numeric)
        body += ["            o = r * width", f"            x = {terms}",
                 "            if x - x != 0.0: nonfinite(r, t)"]
    steps = []
    for j, inst in enumerate(instances.values()):
        if inst.fmi3:           # fmi3DoStep inline: its out-arguments, terminateSimulation read back
            env.update({f"d{j}": inst.raw_do_step, f"s{j}": inst.handle, f"i{j}": inst,
                        f"x{j}": inst.terminate_flag})
            args = ", ".join(map(str, inst.raw_do_step_args))
            steps.append(f"            st = d{j}(s{j}, t, hk, 1, {args})\n"
                         f"            if st > 1 or x{j}.value: i{j}.step_failed(max(st, 2), t, hk)")
            continue
        env.update({f"d{j}": inst.do_step, f"s{j}": inst.handle, f"i{j}": inst})
        steps.append(f"            st = d{j}(s{j}, t, hk, 1)\n"
                     f"            if st > 1: i{j}.step_failed(st, t, hk)")
    src = "\n".join([
        "def loop(t0, t1, k0, m, n, h, every, base, row_bytes, flag, tick, progress, record_extra, block, nonfinite, count, done):",
        "    r = count[0]",
        "    last = n - 1",
        "    width = row_bytes // 8",
        "    data = base + 8",
        "    j = k0",
        "    try:",
        "        for k in range(k0, m):",
        "            t = t0 + k * h",
        "            hk = h if k < last else t1 - t",
        *steps,
        "            j = k + 1",
        "            t = t0 + j * h if j < n else t1",
        "            row = data + r * row_bytes",
        *body,
        "            if j % every == 0 or j == n:",
        "                if record_extra is not None: record_extra(r, t)",
        "                block[r * width] = t",
        "                r += 1",
        "                count[0] = r",
        "            if flag[0]: raise KeyboardInterrupt('interrupted at t = %r' % t)",
        "            if tick and j % tick == 0: progress(t, t1)",
        "    finally:",
        "        done[0] = j",
        "    return r",
    ])
    exec(_compile_source(src, "cosim fixed-step loop"), env)
    return env["loop"]


def nonfinite_error(exchange, values, t):
    """The CosimError for the first exchanged value in ``values`` (row order) that is not finite."""
    owners = {slot: key for key, slot in exchange.slots.items()}
    for j, x in enumerate(values):
        if is_finite_type(exchange.types[j]) and not math.isfinite(x):
            comp, var = owners[j]
            inst = exchange.instances[comp]
            return CosimError(comp, "exchange", 3, t, list(inst.log),
                              f"{comp}.{var} = {x!r} is not finite (checked on every exchange; "
                              "simulate(check_finite=False) turns the check off)")
    return None


def _typed_op(op, row, t):
    """The ops of non-Real and transformed connections (outside the zero-copy path)."""
    kind = op[0]
    if kind == "tget":
        _, fn, handle, vrs, n, buf, off, inst, names, function, bits = op
        status = fn(handle, vrs, n, buf)
        if status > 1:
            inst.fail(function, status, t, f"reading {names}")
        if bits:                                  # Int64/UInt64: their own 8 bytes, exact
            ctypes.memmove(row + off, buf, 8 * n)
            return
        view = (ctypes.c_double * n).from_address(row + off)
        for k in range(n):
            view[k] = float(buf[k])
        return
    if kind == "sget":
        _, inst, variables, idx, strings, names = op
        for var, slot in zip(variables, idx):
            strings[slot] = inst.get_value(var, t)
        return
    if kind == "sset":
        _, inst, var, slot, strings, label = op
        inst.set_value(var, strings.get(slot, ""), t)
        return
    _, fn, handle, vrs, buf, off, transform, inst, label, typ, function = op
    if typ in BIT_TYPES:                          # no transformation on these (system.check)
        buf.value = _BIT_CTYPES[typ].from_address(row + off).value
        status = fn(handle, vrs, 1, ctypes.byref(buf))
        if status > 1:
            inst.fail(function, status, t, f"setting {label}")
        return
    x = ctypes.c_double.from_address(row + off).value
    if transform is not None:
        if transform[0] == "linear":
            x = transform[1] * x + transform[2]
        else:
            table = transform[1]
            if x not in table:
                raise CosimError(inst.name, "exchange", 3, t, list(inst.log),
                                 f"connection {label}: value {_show(x, typ)} is not in its "
                                 f"{typ} mapping (sources: {', '.join(_show(v, typ) for v in table)})")
            x = table[x]
    buf.value = x if typ in ("Real", "Float64", "Float32") else (bool(x) if typ == "Boolean" else int(x))
    status = fn(handle, vrs, 1, ctypes.byref(buf))
    if status > 1:
        inst.fail(function, status, t, f"setting {label}")


def _show(x, typ):
    if typ == "Boolean":
        return "true" if x else "false"
    return repr(x) if typ in ("Real", "Float64", "Float32") else repr(int(x))


def _compile_source(src, what):
    """``src`` compiled under a file name ``<what #hash>`` registered in linecache, so that
    tracebacks and pdb show the generated loop's lines (the same loop, the same name)."""
    import hashlib
    import linecache
    name = f"<{what} #{hashlib.sha256(src.encode()).hexdigest()[:12]}>"
    linecache.cache[name] = (len(src), None, src.splitlines(True), name)
    return compile(src, name, "exec")
