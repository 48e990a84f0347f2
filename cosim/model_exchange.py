"""One FMU run as Model Exchange (issue 29, first part): ``simulate("X.fmu",
fmi_type="ModelExchange")``; an FMU that offers only Model Exchange runs so without asking.

The FMU's ODE is integrated by SUNDIALS CVODE as fmpy bundles it (``fmpy.sundials``: BDF with
a dense Newton solver), to every point of the output grid (the communication step of the
co-simulation run: the DefaultExperiment's stepSize, or ``step_size=`` / ``output_interval=``),
with completedIntegratorStep after each. The tolerances: ``rtol`` :data:`ME_RTOL` = 1e-8,
``atol`` :data:`ME_ATOL` = 1e-10 times each state's nominal; the largest internal step is the
run / 50 (as fmpy). Chosen from tests/support/me_solver_study.py (docs in its text): on the
Reference FMUs Dahlquist and VanDerPol CVODE at 1e-8/1e-10 is 4.2e-8 and 1.2e-6 from the exact
answers (fmpy's ME defaults: 6.0e-5 and 9.2e-4) at the cost of fmpy's whole run; scipy's LSODA
is as good, BDF and Radau are 10 to 20 times slower for the same error, and CVODE has the root
finding that event indicators will need.

Events as the standard has them: state events (the event indicators' roots, located by
CVODE's root finding), time events (nextEventTime: the integrator stops there, never steps
over it), step events (fmi2CompletedIntegratorStep / fmi3CompletedIntegratorStep asking for
event mode); at each, event mode's discrete-state updates until none is asked for, the states
read again and the integrator restarted, a row before and a row after (at the same time, as
fmpy records them). terminateSimulation ends the run ("terminated", the rows so far); a failing
call ends it "incomplete" with the rows so far.

Not built yet, and refused by name (a :class:`cosim.errors.SystemDescriptionError`): input
signals, the variable-step mode, ME components in a system of more than one FMU.
"""

import time as clock
from ctypes import c_double
from types import SimpleNamespace

import numpy as np

from .errors import CosimError, Status, SystemDescriptionError
from .cvode import ME_ATOL, ME_RTOL
from .fmi import MAX_EVENT_ITERATIONS, vr_array
from .fmi_me import model_class
from .results import Result, structured
from .settings import VariableStep
from .single_fmu import SingleFMU, component_name, default_experiment, default_outputs, read_fmu

FMI_TYPES = ("CoSimulation", "ModelExchange")


def wants_model_exchange(path, fmi_type):
    """The model description of the ``.fmu`` at ``path`` when it runs as ME (asked for, or the
    FMU has no co-simulation), else None."""
    if fmi_type is not None and fmi_type not in FMI_TYPES:
        raise SystemDescriptionError("fmi_type", f"{fmi_type!r} is not one of {', '.join(FMI_TYPES)}")
    md = read_fmu(path)
    if fmi_type == "ModelExchange":
        if md.modelExchange is None:
            raise SystemDescriptionError(path.name, "has no Model Exchange interface", "fmi_type='CoSimulation'")
        return md
    return md if fmi_type is None and md.coSimulation is None and md.modelExchange is not None else None


ROUTED = "cosim.simulate runs it as the one Model Exchange component of a system"


def _refuse(run, algorithm):
    """What this one-FMU loop does not do (cosim.simulate routes such runs to a system)."""
    if run.input is not None:
        raise SystemDescriptionError("input", "input signals to this one-FMU Model Exchange loop", ROUTED)
    if isinstance(algorithm, VariableStep):
        raise SystemDescriptionError("variable_step", "the variable-step mode of this one-FMU loop", ROUTED)


def _grid(single, run):
    t0 = single.start_time() if run.start_time is None else float(run.start_time)
    t1 = single.stop_time(t0) if run.stop_time is None else float(run.stop_time)
    h = run.output_interval or run.step_size or single.step_size(t0, t1)
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0 and h and h > 0):
        raise SystemDescriptionError("experiment", f"start {t0!r}, stop {t1!r}, step {h!r} is not a run")
    n = max(1, int(round((t1 - t0) / h)))
    grid = t0 + h * np.arange(n + 1)
    grid[-1] = t1
    return grid


class Terminated(Exception):
    """The FMU asked to end the simulation (terminateSimulation) at ``time``, in ``where``."""

    def __init__(self, time, where):
        super().__init__(f"the FMU ended the simulation at t = {time!r} ({where}: terminateSimulation)")
        self.time = time


def _event_iteration(inst, t, where):
    """Event mode's discrete-state updates until none is asked for (fmi2NewDiscreteStates /
    fmi3UpdateDiscreteStates), then continuous-time mode. Returns the merged
    :class:`cosim.fmi_me.EventUpdate` (states or nominals changed in any round, the last
    nextEventTime), which must lie after ``t``."""
    values = nominals = False
    for _ in range(MAX_EVENT_ITERATIONS):
        update = inst.update_discrete_states()
        values, nominals = values or update.values_changed, nominals or update.nominals_changed
        if update.terminate:
            raise Terminated(t, where)
        if not update.again:
            break
    else:
        inst.fail(
            inst.UPDATE,
            Status.ERROR,
            t,
            f"{where}: still asks for new discrete states after {MAX_EVENT_ITERATIONS} rounds",
        )
    if update.next_time is not None and not update.next_time > t:
        inst.fail(inst.UPDATE, Status.ERROR, t, f"{where}: nextEventTime {update.next_time!r} is not after t = {t!r}")
    inst.enter_continuous_time_mode()
    return update._replace(values_changed=values, nominals_changed=nominals)


def _start(inst, md, run, t0, t1):
    """Parameters, initialization, the initial event iteration, continuous-time mode; the
    :class:`cosim.fmi_me.EventUpdate` of the initial event iteration."""
    by_name = {v.name: v for v in md.modelVariables}
    inst.setup_experiment(t0, t1)
    for name, value in (run.parameters or {}).items():
        if name not in by_name:
            raise SystemDescriptionError(f"parameter {name!r}", "is not a variable of the FMU")
        inst.set_value(by_name[name], value, t0)
    inst.enter_initialization_mode(t0)
    inst.exit_initialization_mode(t0)
    return _event_iteration(inst, t0, "the initial event iteration")


class _ODE:
    """One FMU's ODE for :func:`cosim.cvode.make_solver`: raw calls in the right-hand side and
    the root function (no Python object per call)."""

    def __init__(self, inst, md):
        self.inst, self.nx, self.nz = inst, md.numberOfContinuousStates, md.numberOfEventIndicators
        self._raw = (inst.handle, *inst.raw_rhs())
        self.get_x, self.get_nominals = inst.get_states, inst.get_nominals

    def rhs(self, t, y, ydot):
        handle, set_time, set_x, get_dx, _ = self._raw
        nx = self.nx
        if nx == 0:
            c_double.from_address(ydot).value = 0.0  # (a dummy state: time events and indicators only)
            return 0
        if set_time(handle, t) > 1 or set_x(handle, y, nx) > 1 or get_dx(handle, ydot, nx) > 1:
            return 1  # recoverable for CVODE: it retries with a smaller step
        return 0

    def roots(self, t, y, gout):
        handle, set_time, set_x, _, get_z = self._raw
        nx = self.nx
        if set_time(handle, t) > 1 or (nx and set_x(handle, y, nx) > 1) or get_z(handle, gout, self.nz) > 1:
            return -1  # (CVODE stops: an FMU that cannot give its indicators)
        return 0

    def put(self, t, x):
        """The time and the states ``x`` (the integrator's) set in the FMU (raw calls; a failing
        one again through the typed call, which raises naming it)."""
        handle, set_time, set_x, _, _ = self._raw
        inst, nx = self.inst, self.nx
        inst.time = t
        if set_time(handle, t) > 1:
            inst.set_time(t)
        if nx and set_x(handle, x, nx) > 1:
            inst.set_states(x, nx)

    def fail(self, t, detail):
        self.inst.fail("CVode", Status.ERROR, t, detail)


def _solver(inst, md, t0, t1, rtol, atol):
    """CVODE on the FMU's ODE (:func:`cosim.cvode.make_solver`); None for an FMU without
    states and event indicators (only time advances)."""
    from .cvode import make_solver

    if not (md.numberOfContinuousStates or md.numberOfEventIndicators):
        return None
    return make_solver(_ODE(inst, md), t0, t1, rtol, atol)


def _reader(inst, record):
    """``read(t) -> row`` of the recorded variables: one raw fmi2GetReal / fmi3GetFloat64 call
    when all are Real (Float64), else one typed get per variable."""
    if all(v.type in ("Real", "Float64") for v in record):
        n = len(record)
        vrs = vr_array([v.valueReference for v in record])
        buf = (c_double * n)()
        view = np.frombuffer(buf, dtype=np.float64)  # the row without a copy per element
        get, args, handle = inst.get_real, inst.value_args(n), inst.handle

        def read(t):
            status = get(handle, vrs, n, buf, *args)
            if status > Status.WARNING:
                inst.fail(inst.GET_REAL, status, t)
            return view.copy()

        return read
    return lambda t: [inst.get_value(v, t) for v in record]


class _Trace:
    """The rows so far: one at each point of the grid, and one before and one after each event
    (at the same time, as fmpy records them)."""

    def __init__(self, read):
        self.read, self.times, self.rows, self.events = read, [], [], 0

    def add(self, t):
        self.times.append(t)
        self.rows.append(self.read(t))

    def event(self, inst, solver, t, where):
        """The event at ``t``: the row before it, the event iteration, the integrator
        restarted, the row after it; the next time event (or None)."""
        self.add(t)
        self.events += 1
        inst.enter_event_mode()
        try:
            update = _event_iteration(inst, t, where)
        except Terminated:
            self.add(t)  # (the values the last update left are readable)
            raise
        if solver is not None:
            solver.restart(t, update.nominals_changed)
        self.add(t)
        return update.next_time


def _integrate(inst, md, grid, trace, next_time, tolerances):
    """Along ``grid`` to its end, handling every event: state events (a root of the event
    indicators, located by CVODE), time events (nextEventTime, never stepped over) and step
    events (completedIntegratorStep). ``next_time``: the first time event (or None)."""
    solver = _solver(inst, md, grid[0], grid[-1], *tolerances)
    ode = _ODE(inst, md)
    step_events = md.modelExchange.needsCompletedIntegratorStep
    trace.add(grid[0])
    i, t = 1, grid[0]
    try:
        while i < len(grid):
            target = grid[i] if next_time is None or next_time > grid[i] else next_time
            if solver is None:
                inst.set_time(target)
                t, root = target, False
            else:
                if next_time is not None:
                    solver.stop_at(next_time)
                t, root = solver.advance(target)
                ode.put(t, solver.px)
            step, terminate = inst.completed_integrator_step() if step_events else (False, False)
            if terminate:
                trace.add(t)
                raise Terminated(t, "completedIntegratorStep")
            timed = next_time is not None and t >= next_time
            if root or timed or step:
                where = "a state event" if root else "a time event" if timed else "a step event"
                next_time = trace.event(inst, solver, t, f"{where} at t = {t!r}")
            elif t >= grid[i]:
                trace.add(t)
            i += t >= grid[i]
    finally:
        del solver


def simulate_me(path, md, run, algorithm, *, rtol=ME_RTOL, atol=ME_ATOL, output_file=None):
    """Run the ``.fmu`` at ``path`` (model description ``md``) alone as Model Exchange; the
    settings as :func:`cosim.simulate`'s (the experiment, plain names, what is recorded:
    :mod:`cosim.single_fmu`'s)."""
    started = clock.perf_counter()
    name = component_name(path)
    single = SingleFMU(name, path, md.fmiVersion, default_experiment(md, path.name), default_outputs(md))
    _refuse(run, algorithm)
    grid = _grid(single, run)
    by_name = {v.name: v for v in md.modelVariables}
    names = list(single.outputs) + [r for r in run.record if r not in single.outputs]
    missing = [n for n in names if n not in by_name]
    if missing:
        raise SystemDescriptionError(f"recorded variable {missing[0]!r}", "is not a variable of the FMU")
    record = [by_name[n] for n in names]
    rc = SimpleNamespace(name=name, model_description=md, fmu=path)
    inst = model_class(md)(rc)
    trace = _Trace(_reader(inst, record))
    status, why = "complete", None
    try:
        first = _start(inst, md, run, grid[0], grid[-1])
        _integrate(inst, md, grid, trace, first.next_time, (rtol, atol))
    except Terminated as exc:
        status, why = "terminated", str(exc)
    except CosimError as exc:
        if not trace.times:
            raise
        status, why = "incomplete", str(exc)  # the rows so far are kept
    finally:
        inst.close()
    times = np.asarray(trace.times, dtype=float)
    rows = np.array(trace.rows, dtype=float).reshape(len(times), len(record))
    values = structured(times, names, rows, [v.type for v in record])
    settings = {"fmi_type": "ModelExchange", "solver": "CVODE (fmpy.sundials, BDF)", "rtol": rtol, "atol": atol}
    message = why or (
        f"simulated {float(grid[0])!r} to {float(grid[-1])!r} as Model Exchange: {len(times)} rows, "
        f"{trace.events} events, CVODE rtol {rtol!r}, atol {atol!r}"
    )
    stats = {"wall_time": clock.perf_counter() - started, "events": trace.events}
    result = Result(values, status, message, stats=stats, settings=settings)
    if output_file is not None:
        result.to_csv(output_file)
    return result


__all__ = ["ME_ATOL", "ME_RTOL", "simulate_me", "wants_model_exchange"]
