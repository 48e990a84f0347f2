"""The co-simulation master: :func:`simulate`, built on :class:`cosim.Simulation`
(cosim/simulation.py: initialization, the step loop, variable steps, states), and the helpers
the result's CSV files (``.incomplete.csv`` after a failure). What it shares with the other runs
lives below it: the time grid in :mod:`cosim.schedule`, deferred Ctrl-C in :mod:`cosim.interrupts`.
"""

import os
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any


from . import console, model_exchange, no_fmu
from .errors import CosimError, SystemDescriptionError, Terminated
from .results import Result, check_csv_names, write_csv
from .settings import FixedStep, RunSettings, VariableStep, check_run
from .schedule import METHODS, grid_steps, time_grid  # noqa: F401 (part of this module's interface)
from .simulation import Simulation
from .ssp import as_system
from .system import System


def simulate(
    system: System | str | Path,
    *,
    run: RunSettings | None = None,
    algorithm: FixedStep | VariableStep | None = None,
    output_file: str | os.PathLike[str] | None = None,
    progress: Callable[..., object] | None = None,
    **keywords: Any,
) -> Result:
    """Co-simulate a system of FMI 2.0 and FMI 3.0 co-simulation FMUs.

    The settings are two records of :mod:`cosim.settings`, ``run=`` (:class:`cosim.RunSettings`)
    and ``algorithm=`` (:class:`cosim.FixedStep` or :class:`cosim.VariableStep`), or their fields
    as keywords (a thin form of them: ``simulate(s, stop_time=2.0)`` is
    ``simulate(s, run=cosim.RunSettings(stop_time=2.0))``, ``variable_step=True`` picks
    VariableStep); the defaults are the records'. Checked once, before any FMU is instantiated.

    Parameters
    ----------
    system : System or str or Path
        A :class:`cosim.System`, or the path of an ``.ssp`` archive or ``.ssd`` file.
    run, algorithm : RunSettings, FixedStep or VariableStep, optional
        The settings as records (default: ``RunSettings()``, ``FixedStep()``); the Other
        Parameters below are their fields, as keywords (the thin form).
    output_file : str or Path, optional
        Write the result as CSV there (atomically). After a failure the rows computed
        before it go to ``<stem>.incomplete.csv`` instead.
    progress : callable, optional
        ``progress(t, stop_time)``, called about every 1 % of the run (variable-step mode:
        also every ``cosim.simulation.PROGRESS_STEPS`` accepted steps, so that a run that
        crawls still reports); a callable with a parameter ``steps`` (as
        :class:`cosim.console.Progress`) gets ``steps=`` the steps done so far too.

    Other Parameters
    ----------------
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
        Record every ``output_interval`` (a multiple of the step); default every step. In
        variable-step mode the steps land on the output points and the rows are those points.
    record : sequence of str
        Extra variables to record beside the connected outputs.
    variable_step : bool
        Step-doubling error control with rollback through fmi2Get/SetFMUstate.
    rtol, atol, min_step, max_step : float
        Tolerances and step limits of the variable-step mode. Defaults: rtol = atol = 0.03
        (``cosim.settings.VARIABLE_RTOL``, ``VARIABLE_ATOL``; tuned on the CSTR paper's case 2,
        measured again on generic systems in docs/master.md), the error held per unit step;
        min_step the system's step size when neither tolerance is given (then a run never takes
        more steps than the fixed-step default), else 1e-9 of the run; max_step the run.
    at_min_step : {"warn", "stop"}
        Variable-step mode, when the step is pinned at min_step with the error over the
        tolerance for ``cosim.simulation.PINNED_STEPS`` (100) steps in a row: "warn" (default)
        says so once (a :class:`cosim.MinStepWarning` naming the time, the variable whose
        error dominates and that error against the tolerance) and goes on, accepting steps
        over the tolerance as before; "stop" raises :class:`cosim.MinStepError` (a
        CosimError, the rows so far in ``exc.result``) with the same words. Single steps at
        min_step (a discontinuity crossed) are neither.
    input : numpy structured array, optional
        Input signals as fmpy's ``input=``: the first field is the time, the others name
        unconnected ``component.variable`` inputs (or tunable parameters); see
        :mod:`cosim.inputs` for the interpolation (fmpy's).
    loop_tolerance, max_loop_iterations : float, int
        Fixed-point iteration of algebraic loops.
    check_finite : bool
        A non-finite exchanged value (NaN, inf) stops the run with a CosimError naming the
        variable and the time (default). False turns the check off.
    max_memory : int
        Bytes the recorded rows and the time grid may take; a larger run is refused before
        the first step, with the numbers (default 4 GiB).
    fmi_type : {"CoSimulation", "ModelExchange"}, optional
        For the path of a single ``.fmu``: run it as Model Exchange (:mod:`cosim.model_exchange`:
        CVODE to the output grid, ``rtol``/``atol`` then the solver's, defaults 1e-8 and 1e-10
        times the states' nominals). Default: co-simulation, or ME for an FMU that has only ME.
        For a system: the implementation of every component that names none (its
        ``implementation``; ME components are integrated together, :mod:`cosim.me_system`).
        Not built yet, refused by name: ME with input signals or the variable step.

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
    fmi_type = keywords.pop("fmi_type", None)
    me = _model_exchange(system, fmi_type)
    if me is not None:
        return _simulate_me(me, run, algorithm, output_file, progress, keywords)
    run, algorithm = check_run(run=run, algorithm=algorithm, output_file=output_file, progress=progress, **keywords)
    return _simulate_system(system, run, algorithm, output_file, progress, fmi_type)


def _simulate_system(system, run, algorithm, output_file, progress, fmi_type):
    """A system (or one FMU as the one component of a system) with checked settings."""
    system, owned = as_system(system)
    try:
        runs_as = _with_fmi_type(system, fmi_type)
        if not system.components and system.system_connectors is not None:  # an SSD without FMUs
            if run.input is not None:
                raise SystemDescriptionError("input", "an SSD without FMUs has no inputs to drive")
            return no_fmu.simulate(system, run, algorithm, output_file=output_file, progress=progress)
        sim = Simulation(runs_as, run=run, algorithm=algorithm)
        with sim:
            return _run(sim, output_file, progress)
    finally:
        if owned:
            system.close()


def _model_exchange(system, fmi_type):
    """``(path, model description)`` of the single ``.fmu`` to run as Model Exchange (asked for with ``fmi_type``, or
    the FMU has only ME), else None; ME in a system and an unknown ``fmi_type`` are refused."""
    if isinstance(system, (str, Path)) and str(system).lower().endswith(".fmu"):
        md = model_exchange.wants_model_exchange(Path(system), fmi_type)
        return None if md is None else (Path(system), md)
    if fmi_type not in (None, "CoSimulation", "ModelExchange"):
        model_exchange.wants_model_exchange(None, fmi_type)  # refuses it by name
    return None


def _with_fmi_type(system, fmi_type):
    """``system`` with ``fmi_type`` as the implementation of every component that names none
    (or "any"): a system's ``fmi_type`` runs all its components so."""
    if fmi_type is None:
        return system
    components = [
        replace(c, implementation=fmi_type) if c.implementation in (None, "any") else c for c in system.components
    ]
    return replace(system, components=components)


def _simulate_me(me, run, algorithm, output_file, progress, keywords):
    """A single FMU as Model Exchange (:mod:`cosim.model_exchange`): ``rtol``/``atol`` are the ME
    solver's (defaults ``ME_RTOL`` 1e-8, ``ME_ATOL`` 1e-10). With an input table or in the
    variable-step mode (there ``rtol``/``atol`` are the step control's) it runs as the one ME
    component of a system."""
    variable = bool(keywords.get("variable_step")) or bool(getattr(algorithm, "variable_step", False))
    tolerances = {} if variable else {k: keywords.pop(k) for k in ("rtol", "atol") if k in keywords}
    defaults = {"rtol": model_exchange.ME_RTOL, "atol": model_exchange.ME_ATOL}
    for k, v in tolerances.items():
        if not (isinstance(v, (int, float)) and 0 < v < 1):
            raise SystemDescriptionError(k, f"{v!r} is not a tolerance in (0, 1)")
    run, algorithm = check_run(run=run, algorithm=algorithm, output_file=output_file, progress=progress, **keywords)
    path, md = me
    for k, v in tolerances.items():  # rtol= of one ME FMU is its solver's: me_rtol= in a system
        if getattr(run, f"me_{k}") is not None:
            raise SystemDescriptionError(k, f"given with me_{k}, its other name", f"one of {k}= and me_{k}=")
        run = replace(run, **{f"me_{k}": v})
    if run.input is not None or algorithm.variable_step:  # the one ME component of a system
        return _simulate_system(path, run, algorithm, output_file, progress, "ModelExchange")
    solver = {k: defaults[k] if getattr(run, f"me_{k}") is None else getattr(run, f"me_{k}") for k in defaults}
    return model_exchange.simulate_me(path, md, run, algorithm, output_file=output_file, **solver)


def incomplete_path(output_file):
    """Where the rows of a run that did not reach its stop time go: ``<stem>.incomplete.csv``."""
    p = Path(output_file)
    return p.with_name(p.stem + ".incomplete" + (p.suffix or ".csv"))


class _IncompleteRows:
    """The rows so far as ``<stem>.incomplete.csv``, written once: by the run's own failure
    path, or as a command's last words when a second signal ends it during an FMU's call
    (another thread; the rows below the recorder's count are complete)."""

    def __init__(self, sim, output_file):
        self.sim, self.output_file = sim, output_file
        self._lock = threading.RLock()  # (a second signal may end the command inside write)
        self._done = False

    def write(self, values):
        with self._lock:
            if self._done or self.output_file is None:
                return
            write_csv(incomplete_path(self.output_file), values)
            self._done = True

    def last_words(self):
        recorder = self.sim.recorder
        if recorder is not None:
            self.write(recorder.values())


def _run(sim, output_file, progress):
    """Drive a :class:`cosim.Simulation` from its start to its stop time: the result, with
    status "terminated" when an FMU ended the run, the CSV file (``.incomplete.csv`` after a
    failure)."""
    rows = _IncompleteRows(sim, output_file)
    with console.last_words(rows.last_words):
        try:
            sim.initialize()
            if output_file is not None:
                check_csv_names(sim.recorder.columns)  # before the first step
            sim.advance_to(sim.stop_time, progress)
        except Terminated as end:
            sim.stats["terminated_by"] = end.component
            sim.stats["last_successful_time"] = end.last_successful_time
            result = sim.result()
            t_end = float(result.values["time"][-1]) if len(result.values) else sim.start_time
            result.status, result.message = "terminated", f"{end}; rows up to t = {t_end!r} kept"
            if output_file is not None:
                write_csv(output_file, result.values)
            return result
        except (CosimError, KeyboardInterrupt) as exc:  # Ctrl-C too: the rows so far are kept
            partial = sim.result(status="incomplete", message=str(exc))
            exc.result = partial
            rows.write(partial.values)
            raise
    result = sim.result()
    if output_file is not None:
        write_csv(output_file, result.values)
    return result
