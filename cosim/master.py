"""The co-simulation master: initialization, the step loop, variable steps, results.

Entry point: :func:`simulate`.
"""
import contextlib
import ctypes
import math
import signal
import threading
import time as _time
from pathlib import Path

import numpy as np

from . import schedule
from .errors import AlgebraicLoopError, CosimError, SystemDescriptionError
from .fmi import Instance, real_array, vr_array
from .results import Result, structured, write_csv
from .ssp import load_system
from .system import System, check

METHODS = ("gauss-seidel", "jacobi")
_DOUBLE = ctypes.sizeof(ctypes.c_double)


def time_grid(start_time, stop_time, step_size):
    """The communication points ``t_n = t0 + n*h``; the last one is exactly the stop time.

    When ``(stop - t0)/h`` is an integer up to 1e-9 relative, every step has size h (the
    last point is set to the stop time, not accumulated); otherwise the last step is shorter.
    """
    ratio = (stop_time - start_time) / step_size
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        n = math.ceil(ratio)
    grid = [start_time + k * step_size for k in range(n)]
    grid.append(stop_time)
    return grid


class _Exchange:
    """The compiled exchange: closures over raw FMI calls and preallocated buffers."""

    def __init__(self, plan, instances, resolved, loop_tolerance, max_loop_iterations):
        self.instances = instances
        self.slots = {}                 # (component, output) -> (buffer, index)
        self.ops = []
        self.loop_tolerance = loop_tolerance
        self.max_loop_iterations = max_loop_iterations
        self.buffers = []               # [(component, [outputs], buffer)] in plan order
        for op in plan:
            if isinstance(op, schedule.Get):
                self.ops.append(self._get_op(op, resolved))
            elif isinstance(op, schedule.Set):
                self.ops.append(self._set_op(op, resolved))
            else:
                self.ops.append(self._loop_op(op, resolved))

    def _get_op(self, op, resolved):
        inst = self.instances[op.component]
        rc = resolved.components[op.component]
        vrs = vr_array([rc.variables[o].valueReference for o in op.outputs])
        buf = real_array([0.0] * len(op.outputs))
        for i, o in enumerate(op.outputs):
            self.slots[(op.component, o)] = (buf, i)
        self.buffers.append((op.component, list(op.outputs), buf))
        fn, handle, n = inst.get_real, inst.handle, len(op.outputs)

        def get(t):
            status = fn(handle, vrs, n, buf)
            if status > 1:
                inst.fail("fmi2GetReal", status, t, f"reading {', '.join(op.outputs)}")
        return get

    def _set_op(self, op, resolved):
        inst = self.instances[op.component]
        rc = resolved.components[op.component]
        vrs = vr_array([rc.variables[i].valueReference for i, _ in op.inputs])
        srcs = [self.slots[src] for _, src in op.inputs]
        fn, handle, n = inst.set_real, inst.handle, len(op.inputs)
        buf0, i0 = srcs[0]
        if all(b is buf0 and i == i0 + k for k, (b, i) in enumerate(srcs)):
            ptr = ctypes.byref(buf0, i0 * _DOUBLE)          # zero copy: a contiguous run

            def set_(t):
                status = fn(handle, vrs, n, ptr)
                if status > 1:
                    inst.fail("fmi2SetReal", status, t, f"setting {', '.join(i for i, _ in op.inputs)}")
            return set_
        stage = real_array([0.0] * n)

        def set_copy(t):
            for k, (b, i) in enumerate(srcs):
                stage[k] = b[i]
            status = fn(handle, vrs, n, stage)
            if status > 1:
                inst.fail("fmi2SetReal", status, t, f"setting {', '.join(i for i, _ in op.inputs)}")
        return set_copy

    def _loop_op(self, op, resolved):
        """Fixed-point iteration over a loop of direct feedthrough."""
        gets, sets = [], []
        feeds = {}
        for a, b in resolved.connections:
            feeds.setdefault(b.component, []).append((b.name, (a.component, a.name)))
        for comp, out in op.nodes:
            g = schedule.Get(comp, [out])
            gets.append(self._get_op(g, resolved))
        loop_comps = []
        for comp, _ in op.nodes:
            if comp not in loop_comps:
                loop_comps.append(comp)
        for comp in loop_comps:
            pending = [(i, src) for i, src in feeds.get(comp, ()) if src in self.slots]
            if pending:
                sets.append(self._set_op(schedule.Set(comp, pending), resolved))
        slots = [self.slots[n] for n in op.nodes]
        names = [f"{c}.{o}" for c, o in op.nodes]
        tol, max_it = self.loop_tolerance, self.max_loop_iterations

        def loop(t):
            for g in gets:
                g(t)
            previous = [b[i] for b, i in slots]
            for iteration in range(max_it):
                for s in sets:
                    s(t)
                for g in gets:
                    g(t)
                current = [b[i] for b, i in slots]
                change = max(abs(c - p) / (1.0 + abs(c)) for c, p in zip(current, previous))
                if not math.isfinite(change):
                    break
                if change <= tol:
                    return
                previous = current
            raise AlgebraicLoopError(
                "+".join(loop_comps), "fixed-point iteration", 3, t, [],
                f"algebraic loop {' -> '.join(names)} did not converge in {max_it} iterations "
                f"(last relative change {change:.3g}, tolerance {tol:g}); values {current}")
        return loop

    def __call__(self, t):
        for op in self.ops:
            op(t)

    def snapshot(self):
        return [v for _, _, buf in self.buffers for v in buf]


class _Recorder:
    """Preallocated rows; a row is copied from the exchange buffers with memmove."""

    def __init__(self, exchange, extra, instances, resolved, capacity):
        self.columns, self.sources = [], []
        offset = 1
        for comp, outs, buf in exchange.buffers:
            self.columns += [f"{comp}.{o}" for o in outs]
            self.sources.append((ctypes.addressof(buf), len(outs) * _DOUBLE, offset))
            offset += len(outs)
        self.extra = []
        for rv in extra:
            self.columns.append(rv.path)
            self.extra.append((instances[rv.component], resolved.components[rv.component]
                               .variables[rv.name], offset))
            offset += 1
        self.width = offset
        self.data = np.empty((max(capacity, 1), self.width))
        self.n = 0

    def __call__(self, t):
        if self.n == len(self.data):
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        row = self.data[self.n]
        row[0] = t
        base = row.ctypes.data
        for addr, nbytes, off in self.sources:
            ctypes.memmove(base + off * _DOUBLE, addr, nbytes)
        for inst, var, off in self.extra:
            row[off] = float(inst.get_value(var, t))
        self.n += 1

    def values(self):
        d = self.data[: self.n]
        return structured(d[:, 0], self.columns, d[:, 1:])


class _DeferredInterrupt:
    """While FMUs run Python in this process, Ctrl-C must not land inside their code (pythonfmu
    would turn it into fmi2Fatal): SIGINT only sets a flag, and the loop raises
    KeyboardInterrupt at the next communication point."""

    def __init__(self):
        self.flag = [False]
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self.flag

    def _handler(self, signum, frame):
        self.flag[0] = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def check_interrupt(flag, t):
    if flag[0]:
        raise KeyboardInterrupt(f"interrupted at t = {t!r}")


def _as_system(system):
    if isinstance(system, System):
        return system, False
    if isinstance(system, (str, Path)):
        return load_system(system), True
    raise SystemDescriptionError("system", f"{system!r} is neither a cosim.System nor the path "
                                 "of an .ssp/.ssd file")


def simulate(system, *, start_time=None, stop_time=None, step_size=None, parameters=None,
             method="gauss-seidel", output_interval=None, record=(), output_file=None,
             variable_step=False, rtol=1e-4, atol=1e-8, min_step=None, max_step=None,
             loop_tolerance=1e-12, max_loop_iterations=100, progress=None):
    """Co-simulate a system of FMI 2.0 co-simulation FMUs.

    Parameters
    ----------
    system : System or str or Path
        A :class:`cosim.System`, or the path of an ``.ssp`` archive or ``.ssd`` file.
    start_time, stop_time, step_size : float, optional
        Override the system's default experiment (step_size is the communication step,
        or the first step in variable-step mode).
    parameters : dict, optional
        ``{"component.variable": value}`` start values, applied after the system's own.
    method : {"gauss-seidel", "jacobi"}
        Gauss-Seidel (default) propagates outputs in dependency order at every
        communication point (no delay on direct feedthrough); Jacobi reads all outputs
        before setting any input (a feedthrough path lags one step).
    output_interval : float, optional
        Record every ``output_interval`` (a multiple of the step); default every step.
    record : sequence of str
        Extra variables to record beside the connected outputs.
    output_file : str or Path, optional
        Write the result as CSV there (atomically). After a failure the rows computed
        before it go to ``<stem>.incomplete.csv`` instead.
    variable_step : bool
        Step-doubling error control with rollback through fmi2Get/SetFMUstate.
    rtol, atol, min_step, max_step : float
        Tolerances and step limits of the variable-step mode.
    loop_tolerance, max_loop_iterations
        Fixed-point iteration of algebraic loops.
    progress : callable, optional
        ``progress(t, stop_time)``, called about every 1 % of the run.

    Returns
    -------
    Result
        ``values`` (structured array), ``status``, ``message``, ``stats``, ``settings``.

    Raises
    ------
    SystemDescriptionError
        A bad system or setting, before any FMU is instantiated.
    CosimError
        A failing FMI call; ``exc.result`` holds the rows computed before it.
    """
    if method not in METHODS:
        raise SystemDescriptionError("method", f"{method!r} is not a method",
                                     "one of " + ", ".join(map(repr, METHODS)))
    system, owned = _as_system(system)
    try:
        resolved = check(system, parameters=parameters, start_time=start_time,
                         stop_time=stop_time, step_size=step_size, record=record,
                         need_step=not variable_step)
        t0, t1 = resolved.start_time, resolved.stop_time
        h = resolved.step_size if resolved.step_size is not None else (t1 - t0) / 100.0
        every = 1
        if output_interval is not None:
            if variable_step:
                raise SystemDescriptionError("output_interval", "is not used in variable-step "
                                             "mode (every accepted step is recorded)")
            if not (isinstance(output_interval, (int, float)) and output_interval > 0):
                raise SystemDescriptionError("output_interval", f"{output_interval!r} must be > 0")
            every = round(output_interval / h)
            if every < 1 or abs(every * h - output_interval) > 1e-9 * output_interval:
                raise SystemDescriptionError("output_interval", f"{output_interval!r} is not a "
                                             f"multiple of the step size {h!r}")
        if variable_step:
            lo = min_step if min_step is not None else (t1 - t0) * 1e-9
            hi = max_step if max_step is not None else (t1 - t0)
            for name, v in (("rtol", rtol), ("atol", atol), ("min_step", lo), ("max_step", hi)):
                if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                    raise SystemDescriptionError(name, f"{v!r} must be a finite number > 0")
            if lo > hi:
                raise SystemDescriptionError("min_step", f"{lo!r} is larger than max_step {hi!r}")
            for rc in resolved.components.values():
                if not rc.model_description.coSimulation.canGetAndSetFMUstate:
                    raise SystemDescriptionError(f"component {rc.name!r}", "cannot get and set its "
                                                 "FMU state, which variable-step mode needs")
        settings = {"start_time": t0, "stop_time": t1, "step_size": h, "method": method,
                    "output_interval": h * every if not variable_step else None,
                    "variable_step": bool(variable_step)}
        if variable_step:
            settings.update(rtol=rtol, atol=atol, min_step=lo, max_step=hi)
        return _run(resolved, settings, every, output_file, progress, loop_tolerance,
                    max_loop_iterations)
    finally:
        if owned:
            system.close()


def _run(resolved, settings, every, output_file, progress, loop_tolerance, max_loop_iterations):
    t0, t1, h = settings["start_time"], settings["stop_time"], settings["step_size"]
    instances = {}
    recorder = None
    stats = {"steps": 0, "rejected": 0, "do_step_calls": 0}
    wall = _time.perf_counter()
    t = t0
    try:
        with contextlib.ExitStack() as stack:
            interrupted = stack.enter_context(_DeferredInterrupt())
            for name, rc in resolved.components.items():
                inst = Instance(rc)
                instances[name] = inst
                stack.callback(inst.close)
            plan = (schedule.gauss_seidel_plan(resolved) if settings["method"] == "gauss-seidel"
                    else schedule.jacobi_plan(resolved))
            init_exchange = _Exchange(schedule.gauss_seidel_plan(resolved), instances, resolved,
                                      loop_tolerance, max_loop_iterations)
            exchange = _Exchange(plan, instances, resolved, loop_tolerance, max_loop_iterations)
            for name, inst in instances.items():
                inst.call("fmi2SetupExperiment", t0, inst.fmu.setupExperiment,
                          startTime=t0, stopTime=t1)
                for var, value in resolved.components[name].start_values:
                    inst.set_value(var, value, t0)
            for inst in instances.values():
                inst.call("fmi2EnterInitializationMode", t0, inst.fmu.enterInitializationMode)
                inst.initialized = True
            init_exchange(t0)                         # u(t0) from w(t0), in dependency order
            for inst in instances.values():
                inst.call("fmi2ExitInitializationMode", t0, inst.fmu.exitInitializationMode)
            if settings["variable_step"]:
                recorder = _Recorder(exchange, resolved.record, instances, resolved, 1024)
                t = _variable_loop(exchange, init_exchange, instances, recorder, settings, stats,
                                   progress, interrupted)
            else:
                grid = time_grid(t0, t1, h)
                recorder = _Recorder(exchange, resolved.record, instances, resolved,
                                     (len(grid) - 1) // every + 2)
                t = _fixed_loop(exchange, instances, recorder, grid, h, every, stats, progress,
                                interrupted)
    except CosimError as exc:
        stats["wall_time"] = _time.perf_counter() - wall
        partial = Result(recorder.values() if recorder else _empty(), "incomplete", str(exc),
                         stats, settings)
        exc.result = partial
        if output_file is not None:
            p = Path(output_file)
            write_csv(p.with_name(p.stem + ".incomplete" + (p.suffix or ".csv")), partial.values)
        raise
    stats["wall_time"] = _time.perf_counter() - wall
    result = Result(recorder.values(), "complete",
                    f"simulated {t0!r} to {t!r} in {stats['steps']} steps", stats, settings)
    if output_file is not None:
        write_csv(output_file, result.values)
    return result


def _empty():
    return structured(np.empty(0), [], np.empty((0, 0)))


def _fixed_loop(exchange, instances, recorder, grid, h, every, stats, progress, interrupted):
    steppers = [(inst.do_step, inst.handle, inst) for inst in instances.values()]
    n = len(grid) - 1
    tick = max(1, n // 100) if progress else 0
    ops = exchange.ops
    for k in range(n):
        t = grid[k]
        for op in ops:
            op(t)
        if k % every == 0:
            recorder(t)
        hk = h if k < n - 1 else grid[n] - t
        for fn, handle, inst in steppers:
            status = fn(handle, t, hk, 1)
            if status > 1:
                inst.fail("fmi2DoStep", status, t, f"step size {hk!r}")
        if tick and k % tick == 0:
            progress(t, grid[n])
        if interrupted[0]:
            check_interrupt(interrupted, t)
    t = grid[n]
    exchange(t)
    recorder(t)
    stats["steps"] = n
    stats["do_step_calls"] = n * len(steppers)
    if progress:
        progress(t, t)
    return t


def _variable_loop(exchange, init_exchange, instances, recorder, settings, stats, progress,
                   interrupted):
    """Step doubling: one step H against two steps H/2; the local error of the (first-order)
    co-simulation is estimated by their difference over all exchanged outputs and held
    below ``(atol + rtol*|y|) * H / (t1 - t0)`` (error per unit step), so that the errors
    of all steps add up to about the tolerance. A rejected step is rolled back with
    fmi2SetFMUstate."""
    t0, t1, h = settings["start_time"], settings["stop_time"], settings["step_size"]
    rtol, atol, lo, hi = settings["rtol"], settings["atol"], settings["min_step"], settings["max_step"]
    insts = list(instances.values())
    calls = 0
    span = t1 - t0

    def advance(t, dt):
        nonlocal calls
        for inst in insts:
            status = inst.do_step(inst.handle, t, dt, 0)
            if status > 1:
                inst.fail("fmi2DoStep", status, t, f"step size {dt!r}")
        calls += len(insts)

    t = t0
    exchange(t)
    recorder(t)
    H = min(max(h, lo), hi)
    last_tick = t0
    while t < t1:
        check_interrupt(interrupted, t)
        H = min(H, t1 - t)
        if t1 - (t + H) < lo:
            H = t1 - t
        states = [inst.get_state(t) for inst in insts]
        try:
            advance(t, H)
            exchange(t + H)
            big = exchange.snapshot()
            for inst, s in zip(insts, states):
                inst.set_state(s, t)
            exchange(t)
            advance(t, H / 2)
            exchange(t + H / 2)
            advance(t + H / 2, H / 2)
            exchange(t + H)
            small = exchange.snapshot()
            err = 0.0
            share = H / span
            for a, b in zip(small, big):
                err = max(err, abs(a - b) / ((atol + rtol * max(abs(a), abs(b))) * share))
            if err <= 1.0 or H <= lo:
                t = t + H if t1 - (t + H) > 1e-12 * max(1.0, abs(t1)) else t1
                stats["steps"] += 1
                recorder(t)
            else:
                stats["rejected"] += 1
                for inst, s in zip(insts, states):
                    inst.set_state(s, t)
                exchange(t)
        finally:
            for inst, s in zip(insts, states):
                with contextlib.suppress(Exception):
                    inst.free_state(s, t)
        factor = 2.0 if err == 0.0 else min(2.0, max(0.2, 0.9 / err))   # est ~ H^2, bound ~ H
        H = min(max(H * factor, lo), hi)
        if progress and t - last_tick >= (t1 - t0) / 100:
            progress(t, t1)
            last_tick = t
    stats["do_step_calls"] = calls
    return t
