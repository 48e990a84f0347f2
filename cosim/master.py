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
from .errors import CosimError, SystemDescriptionError, Terminated
from .exchange import Exchange, generate_fixed_loop, nonfinite_error
from .fmi import Extractions, Instance
from .fmitypes import BIT_TYPES
from .recording import Recorder
from .results import Result, structured, write_csv
from .ssp import load_system
from .system import System, check

METHODS = ("gauss-seidel", "jacobi")
_DOUBLE = ctypes.sizeof(ctypes.c_double)
MAX_MEMORY = 4 * 1024**3            # default budget (bytes) for the recorded rows


def grid_steps(start_time, stop_time, step_size):
    """The number of communication steps of :func:`time_grid`, without building it."""
    ratio = (stop_time - start_time) / step_size
    if not math.isfinite(ratio):
        return math.inf
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        n = math.ceil(ratio)
    return n


def time_grid(start_time, stop_time, step_size):
    """The communication points ``t_n = t0 + n*h``; the last one is exactly the stop time.

    When ``(stop - t0)/h`` is an integer up to 1e-9 relative, every step has size h (the
    last point is set to the stop time, not accumulated); otherwise the last step is shorter.
    """
    n = grid_steps(start_time, stop_time, step_size)
    grid = [start_time + k * step_size for k in range(n)]
    grid.append(stop_time)
    return grid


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
                                 "of an .ssp/.ssd file or an .fmu")


def simulate(system, *, start_time=None, stop_time=None, step_size=None, parameters=None,
             method="gauss-seidel", output_interval=None, record=(), output_file=None,
             variable_step=False, rtol=1e-4, atol=1e-8, min_step=None, max_step=None,
             loop_tolerance=1e-12, max_loop_iterations=100, progress=None, check_finite=True,
             max_memory=MAX_MEMORY):
    """Co-simulate a system of FMI 2.0 and FMI 3.0 co-simulation FMUs.

    Parameters
    ----------
    system : System or str or Path
        A :class:`cosim.System`, or the path of an ``.ssp`` archive or ``.ssd`` file, or of
        one ``.fmu`` (:mod:`cosim.single_fmu`: plain variable names ``"h"`` in parameters,
        record and the result, the FMU's DefaultExperiment, its outputs recorded).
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
        Write the result as CSV there (atomically). After a failure or Ctrl-C the rows
        computed before it go to ``<stem>.incomplete.csv`` instead.
    variable_step : bool
        Step-doubling error control with rollback through fmi2Get/SetFMUstate.
    rtol, atol, min_step, max_step : float
        Tolerances and step limits of the variable-step mode.
    loop_tolerance, max_loop_iterations
        Fixed-point iteration of algebraic loops.
    progress : callable, optional
        ``progress(t, stop_time)``, called about every 1 % of the run.
    check_finite : bool
        A non-finite exchanged value (NaN, inf) stops the run with a CosimError naming the
        variable and the time (default). False turns the check off.
    max_memory : int
        Bytes the recorded rows and the time grid may take; a larger run is refused before
        the first step, with the numbers (default 4 GiB).

    Returns
    -------
    Result
        ``values`` (structured array), ``status`` ("complete", or "terminated" when an FMU
        ended the simulation itself: fmi2Discard with fmi2Terminated; the rows up to its last
        communication point are kept), ``message``, ``stats``, ``settings``.

    Raises
    ------
    SystemDescriptionError
        A bad system or setting, before any FMU is instantiated.
    CosimError
        A failing FMI call; ``exc.result`` holds the rows computed before it.
    KeyboardInterrupt
        Ctrl-C, acted on at the next communication point; ``exc.result`` as for CosimError.
    """
    if method not in METHODS:
        raise SystemDescriptionError("method", f"{method!r} is not a method",
                                     "one of " + ", ".join(map(repr, METHODS)))
    system, owned = _as_system(system)
    try:
        if not system.components and system.system_connectors is not None:   # an SSD without FMUs
            from . import no_fmu
            return no_fmu.simulate(system, start_time=start_time, stop_time=stop_time, step_size=step_size,
                                   parameters=parameters, output_interval=output_interval, record=record,
                                   output_file=output_file, variable_step=variable_step, progress=progress,
                                   max_memory=max_memory)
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
        if not variable_step:
            n = grid_steps(t0, t1, h)
            width = len({(a.component, a.name) for a, _ in resolved.connections}) + \
                sum(len(rv.columns) for rv in resolved.record)          # an FMI 3.0 array: its elements
            rows = n // every + 2 if math.isfinite(n) else math.inf
            need = rows * (width + 1) * 8          # the recorded block; no per-step objects
            if not need <= max_memory:
                raise SystemDescriptionError(
                    "experiment", f"{n} steps of {h!r} from {t0!r} to {t1!r}, {rows} recorded rows of "
                    f"{width} values need about {need / 2**20:.0f} MiB, over the budget of "
                    f"{max_memory / 2**20:.0f} MiB", "a larger step_size or output_interval, or max_memory=")
        settings = {"start_time": t0, "stop_time": t1, "step_size": h, "method": method,
                    "output_interval": h * every if not variable_step else None,
                    "variable_step": bool(variable_step)}
        if variable_step:
            settings.update(rtol=rtol, atol=atol, min_step=lo, max_step=hi)
        settings["check_finite"] = bool(check_finite)
        return _run(resolved, settings, every, output_file, progress, loop_tolerance,
                    max_loop_iterations)
    finally:
        if owned:
            system.close()


def _run(resolved, settings, every, output_file, progress, loop_tolerance, max_loop_iterations):
    t0, t1, h = settings["start_time"], settings["stop_time"], settings["step_size"]
    instances = {}
    recorder = None
    exchange_of_run = None
    stats = {"steps": 0, "rejected": 0, "do_step_calls": 0}
    wall = _time.perf_counter()
    t = t0
    try:
        with contextlib.ExitStack() as stack:
            interrupted = stack.enter_context(_DeferredInterrupt())
            extractions = Extractions()
            stack.callback(extractions.close)          # runs after every instance is closed
            for name, rc in resolved.components.items():
                inst = Instance(rc, extractions=extractions)
                instances[name] = inst
                stack.callback(inst.close)
            plan = (schedule.gauss_seidel_plan(resolved) if settings["method"] == "gauss-seidel"
                    else schedule.jacobi_plan(resolved))
            init_exchange = Exchange(schedule.gauss_seidel_plan(resolved), instances, resolved,
                                     loop_tolerance, max_loop_iterations)
            exchange = Exchange(plan, instances, resolved, loop_tolerance, max_loop_iterations)
            exchange_of_run = exchange
            for name, inst in instances.items():
                inst.setup_experiment(t0, t1, resolved.tolerance)   # FMI 3.0: kept for enter_initialization_mode
                for var, value in resolved.components[name].start_values:
                    inst.set_value(var, value, t0)
            for inst in instances.values():
                inst.enter_initialization_mode(t0)
            init_exchange(t0)                         # u(t0) from w(t0), in dependency order
            if settings["check_finite"]:
                err = nonfinite_error(init_exchange, init_exchange.snapshot(), t0)
                if err is not None:
                    raise err
            for inst in instances.values():
                inst.exit_initialization_mode(t0)
            if settings["variable_step"]:
                recorder = Recorder(exchange, resolved.record, instances, resolved, 1024)
                t = _variable_loop(exchange, instances, recorder, settings, stats, progress,
                                   interrupted)
            else:
                n = grid_steps(t0, t1, h)
                recorder = Recorder(exchange, resolved.record, instances, resolved, (n - 1) // every + 2)
                t = _fixed_loop(exchange, instances, recorder, t0, t1, n, h, every, stats, progress,
                                interrupted, settings["check_finite"])
    except Terminated as end:
        stats["wall_time"] = _time.perf_counter() - wall
        stats["terminated_by"] = end.component
        stats["last_successful_time"] = end.last_successful_time
        values = recorder.values() if recorder else _empty()
        t_end = float(values["time"][-1]) if len(values) else t0
        result = Result(values, "terminated", f"{end}; rows up to t = {t_end!r} kept", stats, settings)
        if output_file is not None:
            write_csv(output_file, result.values)
        return result
    except (CosimError, KeyboardInterrupt) as exc:    # Ctrl-C too: the rows so far are kept
        stats["wall_time"] = _time.perf_counter() - wall
        partial = Result(recorder.values() if recorder else _empty(), "incomplete", str(exc),
                         stats, settings)
        exc.result = partial
        if output_file is not None:
            p = Path(output_file)
            write_csv(p.with_name(p.stem + ".incomplete" + (p.suffix or ".csv")), partial.values)
        raise
    stats["wall_time"] = _time.perf_counter() - wall
    _loop_stats(stats, exchange_of_run)
    result = Result(recorder.values(), "complete",
                    f"simulated {t0!r} to {t!r} in {stats['steps']} steps", stats, settings)
    if output_file is not None:
        write_csv(output_file, result.values)
    return result


def _loop_stats(stats, exchange):
    """Sweeps of the algebraic loops' Gauss-Seidel iterations: in all, per solve, the most."""
    if exchange is None or not exchange.loop_stats["loop_solves"]:
        return
    s = exchange.loop_stats
    stats["loop_solves"] = s["loop_solves"]
    stats["loop_sweeps"] = s["loop_sweeps"]
    stats["loop_sweeps_per_solve"] = s["loop_sweeps"] / s["loop_solves"]
    stats["loop_sweeps_max"] = s["loop_sweeps_max"]


def _empty():
    return structured(np.empty(0), [], np.empty((0, 0)))


def _fixed_loop(exchange, instances, rows, t0, t1, n, h, every, stats, progress, interrupted,
                check_finite=True):
    """Steps 0..n-1 with the generated loop, then the exchange and the row at the stop time."""
    loop = generate_fixed_loop(exchange, instances, check_finite)
    tick = max(1, n // 100) if progress else 0
    width = rows.row_bytes // _DOUBLE
    block = (ctypes.c_double * (rows.capacity * width)).from_address(rows.base)

    def nonfinite(r, t):
        values = block[r * width + 1: r * width + 1 + exchange.width]
        err = nonfinite_error(exchange, values, t)
        if err is not None:
            rows.truncate(r)                     # the row of the bad exchange is not kept
            raise err

    started = _time.perf_counter()
    try:
        r = loop(t0, t1, n, h, every, rows.base, rows.row_bytes, interrupted, tick, progress,
                 rows.record_extra if rows.needs_hook else None, block, nonfinite, rows.count)
    except Terminated as end:
        _last_row(end, exchange, instances, rows, check_finite)     # issue 19 item 6
        raise
    finally:
        stats["steps"] = rows.count[0]
    exchange(t1, rows.row_address(r))
    if check_finite:
        nonfinite(r, t1)
    rows.add_row(t1, r)
    stats["loop_time"] = _time.perf_counter() - started
    stats["steps"] = n
    stats["do_step_calls"] = n * len(instances)
    if progress:
        progress(t1, t1)
    return t1


def _last_row(end, exchange, instances, rows, check_finite):
    """Issue 19 item 6: when an FMU ends the simulation in the step from ``end.time`` and its
    last successful time is the end of that step, record the row at that time, as fmpy and the
    Reference FMUs' own results do (Stair: counter 10 at t = 9). The components after it in
    the step order have not made that step yet: they make it first (one failing or ending
    too: no row). The exchange of that row sets no input of the terminating FMU (after a
    terminating doStep FMI allows getting values only); with an algebraic loop no row is
    recorded. A failure while reading the row drops it (the run stays "terminated")."""
    if end.step_size is None:
        return
    t_end = end.time + end.step_size
    if abs(end.last_successful_time - t_end) > 1e-9 * max(1.0, abs(t_end)):
        return                                  # it stopped inside the step: no common time
    names = list(instances)
    for name in names[names.index(end.component) + 1:]:
        inst = instances[name]
        if inst.do_step(inst.handle, end.time, end.step_size, 1) > 1:
            return
    r = rows.count[0]
    try:
        if not exchange.final(end.last_successful_time, rows.row_address(r), instances[end.component]):
            return
        if check_finite:
            values = rows.block[r, 1:1 + exchange.width].tolist()
            if nonfinite_error(exchange, values, end.last_successful_time) is not None:
                return
        rows.add_row(end.last_successful_time, r)
    except CosimError:
        rows.truncate(r)


def _variable_loop(exchange, instances, recorder, settings, stats, progress, interrupted):
    """Step doubling: one step H against two steps H/2; the local error of the (first-order)
    co-simulation is estimated by their difference over every exchanged output and every
    recorded variable (numeric), and held below ``(atol + rtol*|y|) * H / (t1 - t0)``
    (error per unit step), so that the errors of all steps add up to about the tolerance.
    A rejected step, or one an FMU discards (fmi2Discard without fmi2Terminated), is rolled
    back with fmi2SetFMUstate and retried with a smaller step."""
    t0, t1, h = settings["start_time"], settings["stop_time"], settings["step_size"]
    rtol, atol, lo, hi = settings["rtol"], settings["atol"], settings["min_step"], settings["max_step"]
    check_finite = settings.get("check_finite", True)
    insts = list(instances.values())
    calls = 0
    span = t1 - t0
    watched = [(inst, var) for inst, var, _ in recorder.extra if var.type != "String"]

    class _Discarded(Exception):
        pass

    def advance(t, dt):
        nonlocal calls
        for inst in insts:
            status = inst.do_step(inst.handle, t, dt, 0)
            calls += 1
            if status > 1:
                if status == 2 and dt > lo:
                    try:
                        inst.step_failed(status, t, dt)      # Terminated propagates
                    except CosimError:
                        raise _Discarded() from None
                inst.step_failed(status, t, dt)

    def observe(t):
        values = exchange.snapshot()
        if check_finite:
            err = nonfinite_error(exchange, values, t)
            if err is not None:
                raise err
        return [v for v, typ in zip(values, exchange.types) if typ != "String" and typ not in BIT_TYPES] + \
            [float(inst.get_value(var, t)) for inst, var in watched]

    t = t0
    exchange(t)
    observe(t)
    recorder.add_from_scratch(t)
    H = min(max(h, lo), hi)
    last_tick = t0
    while t < t1:
        check_interrupt(interrupted, t)
        H = min(H, t1 - t)
        if t1 - (t + H) < lo:
            H = t1 - t
        states = [inst.get_state(t) for inst in insts]
        try:
            try:
                advance(t, H)
                exchange(t + H)
                big = observe(t + H)
                for inst, s in zip(insts, states):
                    inst.set_state(s, t)
                exchange(t)
                advance(t, H / 2)
                exchange(t + H / 2)
                advance(t + H / 2, H / 2)
                exchange(t + H)
                small = observe(t + H)
            except _Discarded:
                stats["discarded"] = stats.get("discarded", 0) + 1
                err = math.inf
            else:
                err = 0.0
                share = H / span
                for a, b in zip(small, big):
                    err = max(err, abs(a - b) / ((atol + rtol * max(abs(a), abs(b))) * share))
            if err <= 1.0 or (H <= lo and math.isfinite(err)):
                t = t + H if t1 - (t + H) > 1e-12 * max(1.0, abs(t1)) else t1
                stats["steps"] += 1
                recorder.add_from_scratch(t)
            else:
                stats["rejected"] += 1
                for inst, s in zip(insts, states):
                    inst.set_state(s, t)
                exchange(t)
        finally:
            for inst, s in zip(insts, states):
                with contextlib.suppress(Exception):
                    inst.free_state(s, t)
        factor = 2.0 if err == 0.0 else (0.25 if not math.isfinite(err) else min(2.0, max(0.2, 0.9 / err)))
        H = min(max(H * factor, lo), hi)
        if progress and t - last_tick >= (t1 - t0) / 100:
            progress(t, t1)
            last_tick = t
    stats["do_step_calls"] = calls
    return t
