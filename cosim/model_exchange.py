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

Not built yet, and refused by name (a :class:`cosim.errors.SystemDescriptionError`): event
indicators, time events, input signals, the variable-step mode, ME components in a system of
more than one FMU.
"""

import time as clock
from ctypes import byref, c_double
from types import SimpleNamespace

import numpy as np

from .errors import CosimError, Status, SystemDescriptionError
from .fmi import vr_array
from .fmi_me import model_class
from .results import Result, structured
from .settings import VariableStep
from .single_fmu import SingleFMU, component_name, default_experiment, default_outputs, read_fmu

ME_RTOL = 1e-8
ME_ATOL = 1e-10
FMI_TYPES = ("CoSimulation", "ModelExchange")
NOT_YET = "Model Exchange (issue 29: not built yet)"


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


def _refuse(md, name, run, algorithm):
    if md.numberOfEventIndicators:
        raise SystemDescriptionError(
            name, f"has {md.numberOfEventIndicators} event indicator(s): event indicators", NOT_YET
        )
    if run.input is not None:
        raise SystemDescriptionError("input", "input signals to a Model Exchange FMU", NOT_YET)
    if isinstance(algorithm, VariableStep):
        raise SystemDescriptionError("variable_step", "the variable-step mode of a Model Exchange FMU", NOT_YET)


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


def _start(inst, md, run, t0, t1):
    """Parameters, initialization, the initial event iteration, continuous-time mode."""
    by_name = {v.name: v for v in md.modelVariables}
    inst.setup_experiment(t0, t1)
    for name, value in (run.parameters or {}).items():
        if name not in by_name:
            raise SystemDescriptionError(f"parameter {name!r}", "is not a variable of the FMU")
        inst.set_value(by_name[name], value, t0)
    inst.enter_initialization_mode(t0)
    inst.exit_initialization_mode(t0)
    while True:
        need, terminate, next_event = inst.update_discrete_states()
        if terminate:
            raise CosimError(inst.name, "initial event iteration", 0, t0, list(inst.log), "the FMU asked to terminate")
        if next_event is not None:
            raise SystemDescriptionError(inst.name, f"has a time event at t = {next_event!r}: time events", NOT_YET)
        if not need:
            break
    inst.enter_continuous_time_mode()


def _solver_class(inst, nx):
    """fmpy's CVodeSolver with a right-hand side of raw calls and :meth:`advance`."""
    from fmpy.sundials import CV_NORMAL, CVode, CVodeSolver
    from fmpy.sundials.nvector_serial import NV_DATA_S

    set_time, set_x, get_dx = inst.raw_rhs()
    tret = c_double(0.0)
    ptret = byref(tret)
    handle = inst.handle

    class Solver(CVodeSolver):
        def advance(self, t_next):
            """CVode to ``t_next`` (CV_NORMAL: interpolated there); the time and the states
            set in the FMU."""
            flag = CVode(self.cvode_mem, t_next, self.x, ptret, CV_NORMAL)
            if flag < 0:
                code, module, function, message = self.error_info or (flag, "CVODE", "CVode", "failed")
                detail = f"CVode error (code {code}) in {module}, {function}: {message}"
                inst.fail("CVode", Status.ERROR, t_next, detail)
            t = tret.value
            if set_time(handle, t) > 1 or set_x(handle, self.px, nx) > 1:
                inst.set_time(t)  # raises, naming the call
                inst.set_states(self.px, nx)
            return t

        def f(self, t, y, ydot, user_data):
            if (
                set_time(handle, t) > 1
                or set_x(handle, NV_DATA_S(y), nx) > 1
                or get_dx(handle, NV_DATA_S(ydot), nx) > 1
            ):
                return 1  # recoverable for CVODE: it retries with a smaller step
            return 0

    return Solver


def _solver(inst, nx, t0, t1, rtol, atol):
    """CVODE (BDF, dense Newton, no roots) on the FMU's ODE, ``atol`` times the nominals as
    the absolute tolerance, the largest step the run / 50 (fmpy's)."""
    from fmpy.sundials import CVodeSVtolerances

    solver = _solver_class(inst, nx)(
        nx=nx,
        nz=0,
        get_x=inst.get_states,
        set_x=inst.set_states,
        get_dx=inst.get_derivatives,
        get_z=None,
        get_nominals=inst.get_nominals,
        set_time=inst.set_time,
        input=None,
        startTime=t0,
        maxStep=(t1 - t0) / 50.0,
        relativeTolerance=rtol,
    )
    if nx:
        solver.npabstol *= atol / rtol  # fmpy's abstol is rtol * nominal; ours atol * nominal
        CVodeSVtolerances(solver.cvode_mem, rtol, solver.abstol)
    return solver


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
            return view

        return read
    return lambda t: [inst.get_value(v, t) for v in record]


def _integrate(inst, md, grid, record, rtol, atol):
    """The rows on the grid; without continuous states only the time advances."""
    nx = md.numberOfContinuousStates
    solver = _solver(inst, nx, grid[0], grid[-1], rtol, atol) if nx else None
    rows = np.empty((len(grid), len(record)))
    read = _reader(inst, record)
    rows[0] = read(grid[0])
    try:
        for i, t_next in enumerate(grid[1:], 1):
            if solver is None:
                inst.set_time(t_next)
                t = t_next
            else:
                t = solver.advance(t_next)  # the states are set by the step, the time of the last evaluation may differ
            if md.modelExchange.needsCompletedIntegratorStep:
                event, terminate = inst.completed_integrator_step()
                if event or terminate:
                    raise SystemDescriptionError(inst.name, f"asked for an event at t = {t!r}: step events", NOT_YET)
            rows[i] = read(t)
    finally:
        del solver
    return rows


def simulate_me(path, md, run, algorithm, *, rtol=ME_RTOL, atol=ME_ATOL, output_file=None):
    """Run the ``.fmu`` at ``path`` (model description ``md``) alone as Model Exchange; the
    settings as :func:`cosim.simulate`'s (the experiment, plain names, what is recorded:
    :mod:`cosim.single_fmu`'s)."""
    started = clock.perf_counter()
    name = component_name(path)
    single = SingleFMU(name, path, md.fmiVersion, default_experiment(md, path.name), default_outputs(md))
    _refuse(md, path.name, run, algorithm)
    grid = _grid(single, run)
    by_name = {v.name: v for v in md.modelVariables}
    names = list(single.outputs) + [r for r in run.record if r not in single.outputs]
    missing = [n for n in names if n not in by_name]
    if missing:
        raise SystemDescriptionError(f"recorded variable {missing[0]!r}", "is not a variable of the FMU")
    record = [by_name[n] for n in names]
    rc = SimpleNamespace(name=name, model_description=md, fmu=path)
    inst = model_class(md)(rc)
    try:
        _start(inst, md, run, grid[0], grid[-1])
        rows = _integrate(inst, md, grid, record, rtol, atol)
    finally:
        inst.close()
    values = structured(grid, names, rows, [v.type for v in record])
    settings = {"fmi_type": "ModelExchange", "solver": "CVODE (fmpy.sundials, BDF)", "rtol": rtol, "atol": atol}
    message = (
        f"simulated {grid[0]!r} to {grid[-1]!r} as Model Exchange: {len(grid)} rows, CVODE rtol {rtol!r}, atol {atol!r}"
    )
    result = Result(values, message=message, stats={"wall_time": clock.perf_counter() - started}, settings=settings)
    if output_file is not None:
        result.to_csv(output_file)
    return result


__all__ = ["ME_ATOL", "ME_RTOL", "simulate_me", "wants_model_exchange"]
