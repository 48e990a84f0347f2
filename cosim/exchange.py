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
from dataclasses import dataclass

import numpy as np

from . import schedule
from .errors import AlgebraicLoopError, CosimError, Status
from .fmi import real_array, vr_array
from .fmitypes import BIT_TYPES, is_finite_type
from .system import ResolvedLinear

DOUBLE = ctypes.sizeof(ctypes.c_double)
FAILED = int(Status.WARNING)  # a status above it is a failure (a literal in the generated loop)
INT_TYPES = ("Integer", "Enumeration", "Boolean")
ZERO_COPY = ("Real", "Float64")  # row types read and written straight into the row
_BIT_CTYPES = {"Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64}


# -- the ops of a plan: one small record per kind, each running itself ---------------------
# ``sets`` is the instance whose inputs an op sets (None for reads): the final exchange of a
# simulation an FMU ended skips that FMU's inputs.


class _Reader:
    """An op that sets no input (the final exchange runs it for every instance)."""

    __slots__ = ()
    sets = None


class _Setter:
    """An op that sets inputs of its ``instance``."""

    __slots__ = ()

    @property
    def sets(self):
        return self.instance


@dataclass(frozen=True, slots=True)
class RealCall:
    """Reals (FMI 3.0: Float64) read straight into the row at ``offset`` (bytes), or inputs set
    straight from a contiguous run of it (``setting``)."""

    fn: object
    handle: object
    vrs: object
    n: int
    offset: int
    instance: object
    names: str
    setting: bool

    @property
    def sets(self):
        return self.instance if self.setting else None

    def run(self, row, t):
        inst, n = self.instance, self.n
        status = self.fn(self.handle, self.vrs, n, row + self.offset, *inst.value_args(n))
        if status > Status.WARNING:
            inst.fail(
                inst.SET_REAL if self.setting else inst.GET_REAL,
                status,
                t,
                f"{'setting' if self.setting else 'reading'} {self.names}",
            )


@dataclass(frozen=True, slots=True)
class CopySet:
    """Real inputs whose sources are not contiguous in the row: copied into ``stage`` first
    (``sources``: ``(index in stage, byte offset in the row)``), then set by ``call`` (a
    :class:`RealCall` on the stage)."""

    stage: object
    sources: tuple
    call: RealCall

    @property
    def sets(self):
        return self.call.instance

    def run(self, row, t):
        stage = ctypes.addressof(self.stage)
        for k, off in self.sources:
            ctypes.memmove(stage + k * DOUBLE, row + off, DOUBLE)
        self.call.run(stage, t)


@dataclass(frozen=True, slots=True)
class TypedGet(_Reader):
    """Outputs of another type than Real read through the typed buffer ``buf`` into the row
    (as doubles, or as their own 8 bytes for Int64/UInt64: ``bits``)."""

    fn: object
    handle: object
    vrs: object
    n: int
    buf: object
    offset: int
    instance: object
    names: str
    function: str
    bits: bool

    def run(self, row, t):
        n = self.n
        status = self.fn(self.handle, self.vrs, n, self.buf)
        if status > Status.WARNING:
            self.instance.fail(self.function, status, t, f"reading {self.names}")
        if self.bits:  # Int64/UInt64: their own 8 bytes, exact
            ctypes.memmove(row + self.offset, self.buf, 8 * n)
            return
        view = (ctypes.c_double * n).from_address(row + self.offset)
        buf = self.buf
        for k in range(n):
            view[k] = float(buf[k])


@dataclass(frozen=True, slots=True)
class TypedSet(_Setter):
    """One input of another type than Real, or with a transformation (a
    :class:`~cosim.system.ResolvedLinear` or :class:`~cosim.system.ResolvedMapping`), set from
    the row slot at ``offset``."""

    fn: object
    handle: object
    vrs: object
    buf: object
    offset: int
    transform: object
    instance: object
    label: str
    typ: str
    function: str

    def run(self, row, t):
        inst, typ, buf = self.instance, self.typ, self.buf
        if typ in BIT_TYPES:  # no transformation on these (system.check)
            buf.value = _BIT_CTYPES[typ].from_address(row + self.offset).value
        else:
            x = ctypes.c_double.from_address(row + self.offset).value
            transform = self.transform
            if transform is not None:
                if transform.__class__ is ResolvedLinear:
                    x = transform.factor * x + transform.offset
                else:
                    table = transform.table
                    if x not in table:
                        raise CosimError(
                            inst.name,
                            "exchange",
                            Status.ERROR,
                            t,
                            list(inst.log),
                            f"connection {self.label}: value {_show(x, typ)} is not in its "
                            f"{typ} mapping (sources: {', '.join(_show(v, typ) for v in table)})",
                        )
                    x = table[x]
            buf.value = x if typ in ("Real", "Float64", "Float32") else (bool(x) if typ == "Boolean" else int(x))
        status = self.fn(self.handle, self.vrs, 1, ctypes.byref(buf))
        if status > Status.WARNING:
            inst.fail(self.function, status, t, f"setting {self.label}")


@dataclass(frozen=True, slots=True)
class StringGet(_Reader):
    """String outputs, kept in ``strings`` by row slot (the row holds 0 there)."""

    instance: object
    variables: tuple
    slots: tuple
    strings: dict
    names: str

    def run(self, row, t):
        for var, slot in zip(self.variables, self.slots):
            self.strings[slot] = self.instance.get_value(var, t)


@dataclass(frozen=True, slots=True)
class StringSet(_Setter):
    """One String input, from ``strings`` at the source's row slot."""

    instance: object
    variable: object
    slot: int
    strings: dict
    label: str

    def run(self, row, t):
        self.instance.set_value(self.variable, self.strings.get(self.slot, ""), t)


@dataclass(frozen=True, slots=True)
class LoopSolve(_Reader):
    """An algebraic loop, solved by ``solve(row, t)`` (Gauss-Seidel sweeps)."""

    solve: object

    def run(self, row, t):
        self.solve(row, t)


@dataclass(frozen=True, slots=True)
class InputValues(_Reader):
    """The values of an input table set on their components by ``apply(row, t)`` (any
    instance: the final exchange is not made with one)."""

    apply: object

    def run(self, row, t):
        self.apply(row, t)


FAST = (RealCall,)  # the ops the generated loop calls inline


class Exchange:
    """A plan compiled to raw FMI calls on a row of doubles.

    Attributes
    ----------
    columns : list of str
        ``component.output`` of each row slot, in row order.
    ops : list
        One record per call of the plan (:class:`RealCall`, :class:`CopySet`,
        :class:`TypedGet`, :class:`TypedSet`, :class:`StringGet`, :class:`StringSet`,
        :class:`LoopSolve`, :class:`InputValues`), each with ``run(row, t)``.
    """

    def __init__(self, plan, instances, resolved, loop_tolerance, max_loop_iterations):
        self.instances = instances
        self.resolved = resolved
        self.loop_tolerance = loop_tolerance
        self.max_loop_iterations = max_loop_iterations
        self.slots = {}  # (component, output) -> index in the row
        self.columns = []
        self.types = []  # FMI type of each row slot
        self.loop_stats = {"loop_solves": 0, "loop_sweeps": 0, "loop_sweeps_max": 0}
        self.strings = {}  # slot -> str, for String outputs
        self.ops = []
        self.loop_nodes = {}  # id(LoopSolve op) -> its plan's nodes (whose slots it writes)
        self.split = None  # a cosim.lockstep.Split: this process makes its own components' ops only
        for op in plan:
            if isinstance(op, schedule.Get):
                self.ops.extend(self._get(op.component, op.outputs))
            elif isinstance(op, schedule.Set):
                self.ops.extend(self._set(op.component, op.inputs))
            elif isinstance(op, schedule.Loop):
                self.ops.append(LoopSolve(self._loop(op)))
                self.loop_nodes[id(self.ops[-1])] = list(op.nodes)
            else:
                raise TypeError(f"unknown plan step {op!r}")  # by construction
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
            return RealCall(inst.get_real, inst.handle, vrs, len(outputs), idx[0] * DOUBLE, inst, names, False)
        if typ == "String":
            return StringGet(inst, tuple(rc.variables[o] for o in outputs), tuple(idx), self.strings, names)
        fn, ctype, function = inst.typed_raw(typ, "get")
        buf = (ctype * len(outputs))()
        return TypedGet(
            fn, inst.handle, vrs, len(outputs), buf, idx[0] * DOUBLE, inst, names, function, typ in BIT_TYPES
        )

    def _set(self, comp, inputs):
        """The ops setting ``inputs`` of ``comp``: plain Real inputs in one call (zero copy when
        their sources are contiguous in the row), every other input in its own op."""
        inst = self.instances[comp]
        rc = self.resolved.components[comp]
        transforms = self.resolved.transforms
        plain = [(i, s) for i, s in inputs if rc.row_type(i) in ZERO_COPY and (comp, i) not in transforms]
        ops = [self._plain_set(inst, rc, plain)] if plain else []
        for i, src in inputs:
            if (i, src) not in plain:
                ops.append(self._one_set(inst, rc, comp, i, src, transforms.get((comp, i))))
        return ops

    def _plain_set(self, inst, rc, plain):
        """The op setting the plain Real inputs ``plain`` (``(input, source)`` pairs) in one
        call: straight from the row when their sources are contiguous in it, else through a
        staging array."""
        vrs = vr_array([rc.variables[i].valueReference for i, _ in plain])
        idx = [self.slots[src] for _, src in plain]
        names = ", ".join(i for i, _ in plain)
        if idx == list(range(idx[0], idx[0] + len(idx))):  # zero copy: a contiguous run
            return RealCall(inst.set_real, inst.handle, vrs, len(plain), idx[0] * DOUBLE, inst, names, True)
        stage = real_array([0.0] * len(plain))
        return CopySet(
            stage,
            tuple((k, i * DOUBLE) for k, i in enumerate(idx)),
            RealCall(inst.set_real, inst.handle, vrs, len(plain), 0, inst, names, True),
        )

    def _one_set(self, inst, rc, comp, i, src, op):
        """The op setting input ``i`` of ``comp`` from ``src`` alone (a String, a non-Real, or
        through the connection's transformation ``op``)."""
        var = rc.variables[i]
        label = f"{src[0]}.{src[1]} -> {comp}.{i}"
        slot = self.slots[src]
        typ = rc.row_type(i)
        if typ == "String":
            return StringSet(inst, var, slot, self.strings, label)
        if typ == "Real":
            fn, ctype, function = inst.set_real, ctypes.c_double, inst.SET_REAL
        else:
            fn, ctype, function = inst.typed_raw(typ, "set")
        return TypedSet(
            fn,
            inst.handle,
            vr_array([var.valueReference]),
            ctype(),
            slot * DOUBLE,
            op,
            inst,
            label,
            typ,
            function,
        )

    def _loop(self, op):
        """A loop of direct feedthrough, solved by Gauss-Seidel fixed-point sweeps: each
        component's inputs are set from the freshest values, then its outputs read, in the
        loop's order. Warm start: the first reading uses the inputs the FMUs still hold from
        the previous communication point. Sweeps are counted in ``loop_stats``."""
        comps, gets, sweep = self._loop_ops(op)
        offsets = [self.slots[n] for n in op.nodes]
        bits = [self.types[i] in BIT_TYPES for i in offsets]  # compared as integers, exactly
        names = [f"{c}.{o}" for c, o in op.nodes]
        tol, max_it = self.loop_tolerance, self.max_loop_iterations
        stats = self.loop_stats

        def loop(row, t):
            view = (ctypes.c_double * (max(offsets) + 1)).from_address(row)
            ints = (ctypes.c_int64 * (max(offsets) + 1)).from_address(row)

            def read():  # Int64/UInt64 slots: their bits, as ints
                return [ints[i] if b else view[i] for i, b in zip(offsets, bits)]

            for g in gets:  # warm start
                g.run(row, t)
            previous = read()
            current, change = previous, math.inf
            for it in range(1, max_it + 1):
                for o in sweep:
                    o.run(row, t)
                current = read()
                change = max(
                    (abs(c - p) / (1.0 + abs(c)) for c, p, b in zip(current, previous, bits) if not b), default=0.0
                )
                if not math.isfinite(change):
                    break
                if any(b and c != p for c, p, b in zip(current, previous, bits)):
                    change = math.inf  # an integer has converged when unchanged
                if change <= tol:
                    stats["loop_solves"] += 1
                    stats["loop_sweeps"] += it
                    if it > stats["loop_sweeps_max"]:
                        stats["loop_sweeps_max"] = it
                    return
                previous = current
            raise AlgebraicLoopError(
                "+".join(comps),
                "fixed-point iteration",
                Status.ERROR,
                t,
                [],
                f"algebraic loop {' -> '.join(names)} did not converge in {max_it} Gauss-Seidel sweeps "
                f"(last relative change {change:.3g}, tolerance {tol:g}); values {current}",
            )

        return loop

    def _loop_ops(self, op):
        """``(components, gets, sweep)`` of the loop ``op``: its components in the loop's order,
        the ops reading its outputs (the warm start), and one Gauss-Seidel sweep: each
        component's inputs set from the values in the row, then its outputs read."""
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
        return comps, gets, sweep

    def __call__(self, t, row=None):
        """Run the exchange at time t on ``row`` (an address; default the scratch row)."""
        row = self.scratch_addr if row is None else row
        if self.split is not None:
            return self._split_call(t, row)
        for op in self.ops:
            op.run(row, t)

    # -- one group over several processes (cosim.lockstep) --------------------------------
    def attach(self, split):
        """Make this process's ops only, the others' values from the board (``split``)."""
        self.split = split
        kinds = [self._split_kind(i, op) for i, op in enumerate(self.ops)]
        self.split_actions = _reads_first(self.ops, kinds) or _coalesced(kinds)

    def _split_kind(self, i, op):
        """``(kind, owner process, slot ranges)`` of op ``i``: "run" (this process's, or every
        process's: the input table), "publish" (this process's, writing slots), "fetch" (another's,
        writing slots), "skip" (another's, writing none)."""
        split = self.split
        if isinstance(op, InputValues):
            return "run", split.me, ()
        if isinstance(op, LoopSolve):
            nodes = self.loop_nodes[id(op)]
            comp, ranges = nodes[0][0], tuple((self.slots[n], 1) for n in nodes)
        else:
            inst = op.call.instance if isinstance(op, CopySet) else op.instance
            comp = inst.name
            ranges = () if op.sets is not None else ((op.offset // DOUBLE, op.n),)
        owner = split.owner[comp]
        if owner == split.me:
            return ("publish" if ranges else "run"), owner, ranges
        return ("fetch" if ranges else "skip"), owner, ranges

    def _split_call(self, t, row, skip=None):
        split, ops = self.split, self.ops
        split.begin()
        for action in self.split_actions:
            if action[0] == "op":
                op = ops[action[1]]
                if skip is None or op.sets is not skip:
                    op.run(row, t)
            elif action[0] == "publish":
                split.publish(action[1], row, action[2])
            else:
                split.fetch(action[1], row, action[2], action[3])

    def add_inputs(self, apply):
        """The input table's ``apply(row, t)`` first in every exchange."""
        self.ops.insert(0, InputValues(apply))

    def final(self, t, row, skip):
        """The exchange at the time an FMU ended the simulation (the last row): every op but
        those setting inputs of the instance ``skip``. False, and nothing done, when the plan
        has an algebraic loop or an input table (they set inputs of every instance)."""
        if any(isinstance(op, (LoopSolve, InputValues)) for op in self.ops):
            return False
        if self.split is not None:  # every process makes this exchange with this one, as its last
            self.split.board.last.value = self.split.epoch + 1
            self._split_call(t, row, skip)
            self.split.made_last = True  # (the others stop after it on their own: no abort)
            return True
        for op in self.ops:
            if op.sets is not skip:
                op.run(row, t)
        return True

    def snapshot(self):
        return self.scratch[: self.width].tolist()


def generate_fixed_loop(exchange, instances, check_finite=True, early=None):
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
    when the sum is not finite. Returns the number of rows kept. With ``early`` (a
    :class:`cosim.early_return.EarlyReturnStep`) the doSteps are its ``step(t, hk)``.
    """
    env = {}
    lines = _exchange_lines if exchange.split is None else _split_lines
    body = lines(exchange, env, check_finite)
    last, stop = "", []  # a split run: another process's FMU may end the run at this exchange
    if exchange.split is not None:
        env.update(sp_last=exchange.split.last_now, sp_stop=exchange.split.stop_after_last)
        last, stop = " or sp_last()", ["            sp_stop()"]
    if early is not None:
        env["early_step"] = early.step
        steps = ["            early_step(t, hk)"]
    else:
        steps = _step_lines(instances, env)
    src = "\n".join(
        [
            # the generated function's signature, one line as a traceback shows it (hence the noqa)
            "def loop(t0, t1, k0, m, n, h, every, base, row_bytes, flag, tick, progress, record_extra, block, nonfinite, count, done):",  # noqa: E501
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
            f"            if j % every == 0 or j == n{last}:",
            "                if record_extra is not None: record_extra(r, t)",
            "                block[r * width] = t",
            "                r += 1",
            "                count[0] = r",
            *stop,
            "            if flag[0]: raise KeyboardInterrupt('interrupted at t = %r' % t)",
            "            if tick and j % tick == 0: progress(t, t1, j)",
            "    finally:",
            "        done[0] = j",
            "    return r",
        ]
    )
    exec(_compile_source(src, "cosim fixed-step loop"), env)
    return env["loop"]


def _exchange_lines(exchange, env, check_finite):
    """The fixed-step loop's lines of the exchange (its ops' calls, the RealCalls inline) and,
    with ``check_finite``, of the sum of the row's numeric values; their names go into ``env``."""
    body = []
    for i, op in enumerate(exchange.ops):
        env[f"op{i}"] = op.run
        if isinstance(op, FAST):  # the call inline, op.run on failure
            env.update({f"f{i}": op.fn, f"c{i}": op.handle, f"v{i}": op.vrs})
            tail = "".join(f", {a}" for a in op.instance.value_args(op.n))  # FMI 3.0: nValues
            body.append(f"            if f{i}(c{i}, v{i}, {op.n}, row + {op.offset}{tail}) > {FAILED}: op{i}(row, t)")
        else:
            body.append(f"            op{i}(row, t)")
    return body + (_finite_lines(exchange) if check_finite else [])


def _finite_lines(exchange):
    """The fixed-step loop's lines summing the row's numeric values (a sum not finite: ``nonfinite``)."""
    numeric = [j for j, typ in enumerate(exchange.types) if is_finite_type(typ)]  # integers: always finite
    if not numeric:
        return []
    terms = " + ".join(f"block[o + {j + 1}]" for j in numeric)
    return ["            o = r * width", f"            x = {terms}", "            if x - x != 0.0: nonfinite(r, t)"]


def _reads_first(ops, kinds):
    """The actions of a split exchange whose reads all come before its sets (Jacobi's): the input
    table, this process's reads and one publication of them, one fetch per other process, this
    process's sets - no process waits for another's reads to make its own. None for another
    exchange (Gauss-Seidel's order is kept: :func:`_coalesced`)."""
    lead = 1 if ops and isinstance(ops[0], InputValues) else 0
    sets = [i for i, op in enumerate(ops) if i >= lead and op.sets is not None]
    if any(ops[i].sets is None for i in range(sets[0] if sets else len(ops), len(ops))):
        return None
    reads = range(lead, sets[0] if sets else len(ops))
    actions = [("op", i) for i in range(lead)]
    own = [i for i in reads if kinds[i][0] == "publish"]
    actions += [("op", i) for i in own]
    if own:
        actions.append(("publish", own[-1], tuple(r for i in own for r in kinds[i][2])))
    owners = sorted({kinds[i][1] for i in reads if kinds[i][0] == "fetch"})
    for q in owners:
        theirs = [i for i in reads if kinds[i][0] == "fetch" and kinds[i][1] == q]
        actions.append(("fetch", theirs[-1], q, tuple(r for i in theirs for r in kinds[i][2])))
    actions += [("op", i) for i in sets if kinds[i][0] == "run"]
    return actions


def _coalesced(kinds):
    """The actions of a split exchange from its ops' kinds (:meth:`Exchange._split_kind`): ``("op",
    i)``, ``("publish", i, ranges)``, ``("fetch", i, owner, ranges)``. Consecutive publications are
    one (made before any wait, and at the end: the last op's index is their mark), consecutive
    fetches from one process are one (made before any op of this process's that may read them)."""
    actions, pub, fetch = [], [], []
    last = {"pub": -1, "fetch": -1, "owner": None}

    def flush_pub():
        if pub:
            actions.append(("publish", last["pub"], tuple(pub)))
            pub.clear()

    def flush_fetch():
        if fetch:
            actions.append(("fetch", last["fetch"], last["owner"], tuple(fetch)))
            fetch.clear()

    for i, (kind, owner, ranges) in enumerate(kinds):
        if kind in ("run", "publish"):
            flush_fetch()
            actions.append(("op", i))
            if kind == "publish":
                pub.extend(ranges)
                last["pub"] = i
        elif kind == "fetch":
            flush_pub()
            if fetch and owner != last["owner"]:
                flush_fetch()
            fetch.extend(ranges)
            last["fetch"], last["owner"] = i, owner
    flush_fetch()
    flush_pub()
    return actions


def _split_lines(exchange, env, check_finite):
    """:func:`_exchange_lines` for an exchange split over processes (:meth:`Exchange.attach`):
    this process's ops inline, the publications and fetches of :func:`_coalesced` between them."""
    split = exchange.split
    env.update(sp_begin=split.begin, sp_pub=split.publish, sp_fetch=split.fetch)
    body = ["            sp_begin()"]
    own = _exchange_lines(exchange, env, False)  # one line per op, in order
    for n, action in enumerate(exchange.split_actions):
        if action[0] == "op":
            body.append(own[action[1]])
        elif action[0] == "publish":
            env[f"a{n}"] = action[2]
            body.append(f"            sp_pub({action[1]}, row, a{n})")
        else:
            env[f"a{n}"] = action[3]
            body.append(f"            sp_fetch({action[1]}, row, {action[2]}, a{n})")
    return body + (_finite_lines(exchange) if check_finite else [])


def _step_lines(instances, env):
    """The fixed-step loop's lines of every instance's doStep (the raw call inline with its
    out-arguments, FMI 3.0; the end the FMU asked for read back); their names go into ``env``."""
    steps = []
    for j, inst in enumerate(instances.values()):
        env.update({f"d{j}": inst.raw_do_step, f"s{j}": inst.handle, f"i{j}": inst})
        args = "".join(f", {a}" for a in inst.raw_do_step_args)
        asked = ""
        if inst.terminate_flag is not None:
            env[f"x{j}"] = inst.terminate_flag
            asked = f" or x{j}.value"
        line = f"            st = d{j}(s{j}, t, hk, 1{args})\n"
        line += f"            if st > {FAILED}{asked}: i{j}.step_failed(st, t, hk)"
        if getattr(inst, "event_flag", None) is not None:  # FMI 3.0 event mode: eventHandlingNeeded
            env[f"e{j}"] = inst.event_flag
            line += f"\n            if e{j}.value: i{j}.handle_event(t, hk)"
        steps.append(line)
    return steps


def nonfinite_error(exchange, values, t):
    """The CosimError for the first exchanged value in ``values`` (row order) that is not finite."""
    owners = {slot: key for key, slot in exchange.slots.items()}
    for j, x in enumerate(values):
        if is_finite_type(exchange.types[j]) and not math.isfinite(x):
            comp, var = owners[j]
            inst = exchange.instances[comp]
            return CosimError(
                comp,
                "exchange",
                Status.ERROR,
                t,
                list(inst.log),
                f"{comp}.{var} = {x!r} is not finite (checked on every exchange; "
                "simulate(check_finite=False) turns the check off)",
            )
    return None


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


def add_loop_stats(stats, exchange):
    """Sweeps of the algebraic loops' Gauss-Seidel iterations: in all, per solve, the most."""
    if exchange is None or not exchange.loop_stats["loop_solves"]:
        return
    s = exchange.loop_stats
    stats["loop_solves"] = s["loop_solves"]
    stats["loop_sweeps"] = s["loop_sweeps"]
    stats["loop_sweeps_per_solve"] = s["loop_sweeps"] / s["loop_solves"]
    stats["loop_sweeps_max"] = s["loop_sweeps_max"]
