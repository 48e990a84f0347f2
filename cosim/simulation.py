"""The stepping API: :class:`Simulation`, one co-simulation driven step by step.

:func:`cosim.simulate` is built on it (``initialize()``, ``advance_to(stop_time)``, ``result()``),
so a run stepped by hand makes the same FMI calls in the same order and gives the same
numbers bit for bit. In fixed-step mode every step, one or many, runs the generated loop of
:func:`cosim.exchange.generate_fixed_loop`.

State at a communication point t (after ``initialize()`` and after every step): every FMU is
at t, the exchange at t has been made (the inputs of the next step are set) and the row at t
is recorded when t is an output point (every ``output_interval``, and the stop time).
"""

import contextlib
import ctypes
import inspect
import math
import numbers
import threading
import time as _time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal


from . import schedule
from .errors import (
    CosimError,
    InvalidValueError,
    MinStepError,
    MinStepWarning,
    Status,
    SystemDescriptionError,
    Terminated,
    ThreadError,
)
from .early_return import EarlyReturnStep
from .exchange import Exchange, add_loop_stats, generate_fixed_loop, nonfinite_error
from .fmi import Extractions
from .fmitypes import BIT_TYPES, is_fmi3
from .lockstep import Proxy, Split
from .inputs import InputTable
from .instances import instantiate_fmu
from .cvode import ME_ATOL, ME_RTOL
from .me_system import start_groups
from .parallel import Partitioned
from .partitions import partition, unsplittable
from .interrupts import DeferredInterrupt, check_interrupt
from .recording import Recorder
from .results import Result, empty_values
from .schedule import grid_steps
from .settings import VARIABLE_ATOL, VARIABLE_RTOL  # noqa: F401 (the defaults, here before)
from .settings import CALL_TIMEOUT, FixedStep, RunSettings, VariableStep
from .settings import settings as settings_of
from .ssp import as_system
from .system import System, check, convert_value, split_path

_DOUBLE = ctypes.sizeof(ctypes.c_double)

# variable step: this many steps in a row at min_step with the error over the tolerance are
# "pinned" (said once, or stopped with at_min_step="stop"); fewer are a discontinuity crossed
PINNED_STEPS = 100
# variable step: progress is reported at least every this many accepted steps (besides every
# 1 % of the run), so that a run that crawls at a tiny step still shows where it is
PROGRESS_STEPS = 200


@dataclass(frozen=True)
class SimulationState:
    """What :meth:`Simulation.save_state` returns: the FMU state of every component (from
    fmi2GetFMUstate, freed when the simulation is closed) and the master's own state at that
    communication point. Pass it to :meth:`Simulation.restore_state` of the same simulation,
    as often as wanted."""

    time: float
    step_index: int  # fixed-step mode: steps done (the point is t0 + k*h)
    rows: object  # the rows recorded up to and including this point (a RowMark)
    fmu_states: tuple  # ((component, fmi2FMUstate), ...)
    row: tuple  # the exchange's row at this point
    strings: tuple  # String slots of the exchange
    next_step: float  # variable-step mode: the step the controller proposes next
    steps: int  # accepted steps so far
    kept: bool  # whether the row at this point is recorded
    owner: int  # id() of the simulation it belongs to
    me_group: object = None  # the Model Exchange group's snapshot (its next time event)


class Simulation:
    """One co-simulation of a system of FMI 2.0 co-simulation FMUs, stepped by hand.

    >>> with cosim.Simulation("CSTRClosedLoop.ssp", step_size=1e-3, stop_time=10.0) as sim:  # doctest: +SKIP
    ...     sim.initialize()
    ...     sim.advance_to(5.0)
    ...     sim.set("controller.k1", -2.0)       # a tunable parameter, from t = 5 on
    ...     saved = sim.save_state()
    ...     while sim.time < sim.stop_time:
    ...         sim.step()
    ...     res = sim.result()

    The settings are those of :func:`cosim.simulate` (minus ``output_file`` and ``progress``,
    which :meth:`advance_to` takes): the records ``run=`` (:class:`cosim.RunSettings`) and
    ``algorithm=`` (:class:`cosim.FixedStep`, :class:`cosim.VariableStep`), or their fields as
    keywords; they are checked when made, the system-dependent checks here, before any FMU is
    instantiated (:class:`SystemDescriptionError`). ``run``, ``algorithm`` hold them as given;
    in variable-step mode ``rtol``, ``atol``, ``min_step``, ``max_step`` are the values as run
    (the defaults filled in). ``close()`` (or leaving the ``with``
    block, also on an error) terminates and frees every instance.

    A value for :meth:`set` and a time for :meth:`advance_to` are checked before any FMU sees
    them (:class:`cosim.errors.InvalidValueError`, naming the variable, the value and what is
    valid). One thread per Simulation: after :meth:`initialize` every method called from
    another thread is refused (:class:`cosim.errors.ThreadError`), nothing is serialized; only
    ``close()`` is allowed from another thread once the initializing one has ended.
    """

    def __init__(
        self,
        system: System | str | Path,
        *,
        run: RunSettings | None = None,
        algorithm: FixedStep | VariableStep | None = None,
        **keywords: Any,
    ) -> None:
        run, algorithm = settings_of(run, algorithm, **keywords)
        self.system, self._owned = as_system(system)
        self._state = "created"
        self.instances: dict[str, Any] = {}  # name -> cosim.fmi.Instance, from initialize()
        self._stack: Any = None  # a contextlib.ExitStack from initialize()
        try:
            self._configure(run, algorithm)
            self._parallel = self._partitioned(run)
        except BaseException:
            self._release_system()
            raise
        self.stats: dict[str, Any] = {"steps": 0, "rejected": 0, "do_step_calls": 0}
        self.time = self.start_time
        self._k = 0  # fixed-step mode: steps done
        self._saved: list[Any] = []  # FMU states to free at close
        self._dirty = False  # set() since the last exchange (Gauss-Seidel re-exchanges)
        self._pinned = None  # variable step: (steps in a row at min_step over the tolerance, worst)
        self._pin_said = False
        self._wall: float | None = None
        self.exchange: Any = None  # a cosim.exchange.Exchange, from initialize()
        self.recorder: Any = None  # a cosim.recording.Recorder, from initialize()
        self._owner: threading.Thread | None = None  # the thread that initialized it (see the class's text)
        self._split: Any = None  # a cosim.lockstep.Split: this process's part of one group (use_split)

    # -- settings ------------------------------------------------------------------------
    def _configure(self, run, algorithm):
        """The settings resolved against the system: the experiment (the system's default
        where the run gives none), the output points, the variable-step bounds, the budget."""
        variable_step = algorithm.variable_step
        resolved = check(
            self.system,
            parameters=run.parameters,
            start_time=run.start_time,
            stop_time=run.stop_time,
            step_size=run.step_size,
            record=run.record,
            need_step=not variable_step,
        )
        t0, t1 = resolved.start_time, resolved.stop_time
        h = resolved.step_size if resolved.step_size is not None else (t1 - t0) / 100.0
        every, interval = _output_every(run.output_interval, h, variable_step)
        if variable_step:  # the tolerances and step bounds as run (the defaults filled in)
            self.rtol, self.atol = algorithm.tolerances()
            self.min_step, self.max_step = _step_bounds(
                resolved, self.rtol, self.atol, algorithm.min_step, algorithm.max_step, algorithm.default_tolerances
            )
        else:
            width = len({(a.component, a.name) for a, _ in resolved.connections}) + sum(
                len(rv.columns) for rv in resolved.record
            )  # an FMI 3.0 array: its elements
            _check_budget(t0, t1, h, every, width, run.max_memory)
            interval = h * every
        _check_me_tolerances(run, resolved)
        _check_isolation(run, resolved)
        self.input = InputTable(resolved, run.input) if run.input is not None else None
        self.run, self.algorithm = run, algorithm
        self.resolved, self.every, self.output_interval = resolved, every, interval
        self.start_time, self.stop_time, self.step_size = t0, t1, h
        self.method, self.variable_step = algorithm.method, variable_step
        self.check_finite = run.check_finite
        self.loop_tolerance, self.max_loop_iterations = algorithm.loop_tolerance, algorithm.max_loop_iterations
        self.n = None if variable_step else grid_steps(t0, t1, h)
        self._max_memory = run.max_memory

    def _partitioned(self, run):
        """``workers`` > 1: the :class:`cosim.parallel.Partitioned` of the system's partitions, or
        None when it has one (why, in ``_workers_note``)."""
        self._workers_note = ""
        if run.workers == 1:
            return None
        early = bool(_early_returners(self.resolved, run, run.early_return and not self.variable_step))
        split = partition(self.resolved, run.workers, early, unsplittable(self.resolved, self.variable_step, early))
        self._workers_note = split.reason
        return Partitioned(self, split, Simulation) if len(split.parts) > 1 else None

    @property
    def workers(self) -> int:
        """The processes this run steps on: ``workers`` as asked, or fewer when the system has
        fewer connected groups (why: the result's message)."""
        return len(self._parallel.partitioning.parts) if self._parallel is not None else 1

    @property
    def settings(self) -> dict[str, Any]:
        """The settings as run, as the result's ``settings`` dict (a new one each time)."""
        out = {
            "start_time": self.start_time,
            "stop_time": self.stop_time,
            "step_size": self.step_size,
            "method": self.method,
            "output_interval": self.output_interval,
            "variable_step": self.variable_step,
        }
        if self.variable_step:
            out.update(
                rtol=self.rtol,
                atol=self.atol,
                min_step=self.min_step,
                max_step=self.max_step,
                at_min_step=self.algorithm.at_min_step,
            )
        out["check_finite"] = self.check_finite
        return out

    # -- life cycle ----------------------------------------------------------------------
    def __enter__(self) -> "Simulation":
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> Literal[False]:
        self.close()
        return False

    def initialize(self) -> None:
        """Instantiate every FMU, set the start values, initialize (the exchange at the start
        time in dependency order), and record the row at the start time."""
        self._check_thread("initialize")
        if self._state != "created":
            raise SystemDescriptionError(
                "initialize", f"the simulation is {self._state}, initialize() comes once, first"
            )
        self._owner = threading.current_thread()
        self._state = "initializing"
        self._wall = _time.perf_counter()
        t0 = self.start_time
        self._stack = contextlib.ExitStack()
        try:
            if self._parallel is not None:
                self._parallel.initialize()
                self.recorder = self._parallel
                self._H = min(max(self.step_size, self.min_step), self.max_step) if self.variable_step else 0.0
            else:
                self._initialize_here(t0)
        except BaseException:
            self._state = "failed"
            raise
        self._state = "running"
        self.time = t0

    def _initialize_here(self, t0):
        """initialize, in this process: the steps 1 to 4 below."""
        with DeferredInterrupt() as interrupted:
            self._instantiate()
            init_exchange = self._exchanges()
            self._enter_initialization(init_exchange)
            if self.variable_step:
                self._first_row_variable()
            else:
                self._first_row_fixed()
            check_interrupt(interrupted, t0)

    def use_split(self, split: Split) -> None:
        """Before :meth:`initialize`: make the FMI calls of the components ``split`` gives this
        process only, the others' values from the board (:mod:`cosim.lockstep`; a partition of
        a run on several workers)."""
        self._split = split

    def _instantiate(self):
        """initialize, 1: every FMU instantiated, closed (then its extraction) by the stack (in a
        split run, the other processes' components as proxies)."""
        stack = self._stack
        extractions = Extractions(self.system.archive_limits)
        stack.callback(extractions.close)  # runs after every instance is closed
        run = self.run
        early = _early_returners(self.resolved, run, run.early_return and not self.variable_step)
        for name, rc in self.resolved.components.items():
            if self._split is not None and not self._split.mine(name):
                self.instances[name] = Proxy(rc, "3.0" if is_fmi3(rc.model_description) else "2.0")
                continue
            inst = instantiate_fmu(
                rc,
                extractions=extractions,
                event_mode=run.event_mode,
                early_return=name in early,
                isolation=run.isolation,
                call_timeout=run.call_timeout,
            )
            self.instances[name] = inst
            stack.callback(inst.close)
        stack.callback(self._free_saved)  # before the instances are closed

    def _exchanges(self):
        """initialize, 2: the run's exchange (its method) and the initialization's exchange
        (Gauss-Seidel), both fed by the input table; returns the latter."""
        resolved = self.resolved
        plan = schedule.gauss_seidel_plan(resolved) if self.method == "gauss-seidel" else schedule.jacobi_plan(resolved)
        init_exchange = Exchange(
            schedule.gauss_seidel_plan(resolved),
            self.instances,
            resolved,
            self.loop_tolerance,
            self.max_loop_iterations,
        )
        self.exchange = Exchange(plan, self.instances, resolved, self.loop_tolerance, self.max_loop_iterations)
        if self.input is not None:
            self.input.bind(self.instances)
            init_exchange.add_inputs(self.input.apply)
            self.exchange.add_inputs(self.input.apply)
        if self._split is not None:
            init_exchange.attach(self._split)
            self.exchange.attach(self._split)
        return init_exchange

    def _enter_initialization(self, init_exchange):
        """initialize, 3: the experiment and start values set, initialization mode entered, the
        exchange at the start time in dependency order, initialization mode left."""
        t0, t1, resolved = self.start_time, self.stop_time, self.resolved
        for name, inst in self.instances.items():
            inst.setup_experiment(t0, t1, resolved.tolerance)  # FMI 3.0: kept for the next call
            for var, value in resolved.components[name].start_values:
                inst.set_value(var, value, t0)
        for inst in self.instances.values():
            inst.enter_initialization_mode(t0)
        init_exchange(t0)  # u(t0) from w(t0), in dependency order
        if self.check_finite:
            err = nonfinite_error(init_exchange, init_exchange.snapshot(), t0)
            if err is not None:
                raise err
        for inst in self.instances.values():
            inst.exit_initialization_mode(t0)
        fed = {comp for comp, _ in self.input.targets} if self.input is not None else ()
        loops = (self.loop_tolerance, self.max_loop_iterations)
        tolerances = (_or(self.run.me_rtol, ME_RTOL), _or(self.run.me_atol, ME_ATOL))
        self._me_group = start_groups(self.instances, resolved, fed, t0, self.stop_time, loops, tolerances)
        if self._me_group is not None:
            self._me_group.start(t0)

    def _first_row_variable(self):
        """initialize, 4 (variable step): the recorder, the first step, the row at t0."""
        t0, resolved = self.start_time, self.resolved
        self.recorder = Recorder(self.exchange, resolved.record, self.instances, resolved, 1024)
        self._H = min(max(self.step_size, self.min_step), self.max_step)
        self.exchange(t0)
        self._observe(t0)
        self.recorder.add_from_scratch(t0)

    def _first_row_fixed(self):
        """initialize, 4 (fixed step): the recorded block, the generated loop, the row at t0."""
        t0, resolved = self.start_time, self.resolved
        self.recorder = rows = Recorder(
            self.exchange, resolved.record, self.instances, resolved, (self.n - 1) // self.every + 2
        )
        early = [i for i in self.instances.values() if getattr(i, "early_flag", None) is not None]
        self._early = EarlyReturnStep(self.instances, self.exchange) if early else None
        own = {n: i for n, i in self.instances.items() if not isinstance(i, Proxy)}  # (the others step elsewhere)
        self._loop = generate_fixed_loop(self.exchange, own, self.check_finite, self._early)
        self._block = (ctypes.c_double * (rows.capacity * (rows.row_bytes // _DOUBLE))).from_address(rows.base)
        self.exchange(t0, rows.row_address(0))
        if self.check_finite:
            self._nonfinite(0, t0)
        rows.add_row(t0, 0)

    def close(self) -> None:
        """Terminate and free every FMU instance (once; also after an error) and the system
        when it was loaded from a path here."""
        if self._state == "closed":
            return
        if self._owner is None or self._owner.is_alive():
            self._check_thread("close")
        if self.stats is not None and self._wall is not None and "wall_time" not in self.stats:
            self.stats["wall_time"] = _time.perf_counter() - self._wall
        try:
            if self._parallel is not None:
                self._parallel.close()
            if self._stack is not None:
                with DeferredInterrupt():  # fmi2Terminate/FreeInstance run FMU code too
                    self._stack.close()
        finally:
            self._state = "closed"
            self._release_system()

    def _release_system(self):
        if self._owned:
            self._owned = False
            self.system.close()

    def _free_saved(self):
        if self.recorder is not None:
            self.recorder.forget_marks()
        for state in self._saved:
            for name, s in state.fmu_states:
                inst = self.instances.get(name)
                if inst is not None and not inst.fatal:
                    with contextlib.suppress(Exception):
                        inst.free_state(s, state.time)
        self._saved.clear()

    def _check_thread(self, what):
        me = threading.current_thread()
        if self._owner is not None and me is not self._owner:
            raise ThreadError(what, self._owner.name, me.name)

    def _running(self, what):
        self._check_thread(what)
        if self._state != "running":
            hint = {
                "created": "call initialize() first",
                "closed": "it is closed",
                "failed": "a failure stopped it; result() holds the rows before it",
            }.get(self._state, "")
            raise SystemDescriptionError(what, f"the simulation is {self._state}", hint)

    # -- stepping ------------------------------------------------------------------------
    def step(self) -> float:
        """One communication step (fixed: ``h``, the last one ends at the stop time; variable:
        one accepted step of the error control). Returns the new time."""
        self._running("step")
        if self.time >= self.stop_time:
            raise SystemDescriptionError("step", f"the simulation is at its stop time {self.stop_time!r}")
        if self._parallel is not None and not self.variable_step:
            return self._together("step")
        if self.variable_step:
            return self._advance_variable(None, None, one=True)
        return self._advance_fixed(self._k + 1, None)

    def advance_to(self, t: float, progress: Callable[..., object] | None = None) -> float:
        """Step up to time t: in fixed-step mode a point of the grid ``t0 + n*h`` (or the stop
        time), all steps in one run of the generated loop; in variable-step mode any time up
        to the stop time (the last step is shortened to land on it). ``progress(t, stop)`` is
        called about every 1 % of the run (see :func:`cosim.simulate`). Returns the new time."""
        self._running("advance_to")
        if (
            isinstance(t, bool)
            or not isinstance(t, numbers.Real)
            or not (math.isfinite(t) and self.time <= t <= self.stop_time)
        ):
            raise InvalidValueError(
                "advance_to",
                "t",
                t,
                f"t = {t!r} is not a time from the current {self.time!r} to the stop time {self.stop_time!r}",
                "a finite number, not a bool",
            )
        t = float(t)
        if self._parallel is not None and not self.variable_step:
            self._grid_index(t)  # (checked here: the partitions' is the same grid)
            return self._together("advance_to", t, progress=progress)
        progress = _with_steps(progress)
        if self.variable_step:
            return self._advance_variable(float(t), progress)
        return self._advance_fixed(self._grid_index(t), progress)

    def _grid_index(self, t):
        t0, h, n = self.start_time, self.step_size, self.n
        if t == self.stop_time:
            return n
        m = round((t - t0) / h)
        if not (0 <= m < n) or abs(t0 + m * h - t) > 1e-9 * max(abs(t), h):
            lo = t0 + math.floor((t - t0) / h) * h
            raise SystemDescriptionError(
                "advance_to",
                f"{t!r} is not on the grid t0 + n*h (t0 = {t0!r}, h = {h!r})",
                f"e.g. {lo!r} or {lo + h!r}",
            )
        return m

    def _advance_fixed(self, m, progress):
        k0 = self._k
        if m <= k0:
            return self.time
        self._flush()
        rows, n, t0, t1, h = self.recorder, self.n, self.start_time, self.stop_time, self.step_size
        tick = max(1, n // 100) if progress else 0
        done = [k0]
        started = _time.perf_counter()
        try:
            with DeferredInterrupt() as interrupted:
                self._loop(
                    t0,
                    t1,
                    k0,
                    m,
                    n,
                    h,
                    self.every,
                    rows.base,
                    rows.row_bytes,
                    interrupted,
                    tick,
                    progress,
                    rows.record_extra if rows.needs_hook else None,
                    self._block,
                    self._nonfinite,
                    rows.count,
                    done,
                )
        except BaseException as exc:
            self._k = done[0]
            self.time = t0 + self._k * h if self._k < n else t1
            self._count_fixed(k0, started)
            self._failed(exc)
            if isinstance(exc, Terminated) and _last_row(exc, self.exchange, self.instances, rows, self.check_finite):
                self.time = exc.last_successful_time
            raise
        self._k = m
        self.time = t0 + m * h if m < n else t1
        self._count_fixed(k0, started)
        if progress and m == n:
            progress(t1, t1, m)
        return self.time

    def _together(self, method, *args, progress=None):
        """A step or an advance of every partition at once (``workers`` > 1)."""
        started = _time.perf_counter()
        try:
            self.time = self._parallel.together(method, self.time, *args, progress=progress)[0]
        except BaseException as exc:
            self.time = self._parallel.time
            self._failed(exc)
            raise
        finally:
            self.stats["loop_time"] = self.stats.get("loop_time", 0.0) + _time.perf_counter() - started
            self.stats["steps"] = self._parallel.local.stats["steps"]
        return self.time

    def _failed(self, exc):
        if isinstance(exc, Terminated):
            self._state = "terminated"
        elif not isinstance(exc, KeyboardInterrupt):
            self._state = "failed"

    def _count_fixed(self, k0, started):
        self.stats["loop_time"] = self.stats.get("loop_time", 0.0) + _time.perf_counter() - started
        self.stats["steps"] = self._k
        self.stats["do_step_calls"] = self._k * len(self.instances)

    def _nonfinite(self, r, t):
        rows, width = self.recorder, self.recorder.row_bytes // _DOUBLE
        values = self._block[r * width + 1 : r * width + 1 + self.exchange.width]
        err = nonfinite_error(self.exchange, values, t)
        if err is not None:
            rows.truncate(r)  # the row of the bad exchange is not kept
            raise err

    def _row_now(self):
        """Address of the row that holds the exchange at the current time, and whether it is kept."""
        rows = self.recorder
        if self.variable_step:
            return None, self._kept_now
        kept = self._k % self.every == 0 or self._k == self.n
        r = rows.count[0] - 1 if kept else rows.count[0]
        return r, kept

    def _flush(self):
        """After set() with Gauss-Seidel: the exchange at the current time again (a value set
        at t propagates through direct feedthrough at t), the row at t re-recorded."""
        if not self._dirty:
            return
        self._dirty = False
        if self.method != "gauss-seidel":
            return
        t = self.time
        rows = self.recorder
        if self.variable_step:
            self.exchange(t)
            self._observe(t)
            if self._kept_now:
                r = rows.count[0] - 1
                ctypes.memmove(rows.row_address(r), self.exchange.scratch_addr, self.exchange.width * _DOUBLE)
                rows.record_extra(r, t)
            return
        r, kept = self._row_now()
        self.exchange(t, rows.row_address(r))
        if self.check_finite:
            self._nonfinite(r, t)
        if kept:
            rows.record_extra(r, t)

    # -- variable step -------------------------------------------------------------------
    def _observe(self, t):
        values = self.exchange.snapshot()
        if self.check_finite:
            err = nonfinite_error(self.exchange, values, t)
            if err is not None:
                raise err
        return [v for v, typ in zip(values, self.exchange.types) if typ != "String" and typ not in BIT_TYPES] + [
            float(inst.get_value(var, t)) for inst, var in self._watched()
        ]

    def _watched(self):
        return [(inst, var) for inst, var, _ in self.recorder.extra if var.type != "String"]

    _kept_now = True

    def _advance_variable(self, target, progress, one=False):
        """Accepted steps of the step-doubling control up to ``target`` (one with ``one``)."""
        self._flush()
        t1 = self.stop_time
        target = t1 if target is None else target
        last_tick, last_steps = self.time, self.stats["steps"]
        try:
            with DeferredInterrupt() as interrupted:
                while self.time < target:
                    check_interrupt(interrupted, self.time)
                    self._variable_step(target)
                    steps = self.stats["steps"]
                    if progress and (
                        self.time - last_tick >= (t1 - self.start_time) / 100 or steps - last_steps >= PROGRESS_STEPS
                    ):
                        progress(self.time, t1, steps)
                        last_tick, last_steps = self.time, steps
                    if one:
                        break
        except BaseException as exc:
            self._failed(exc)
            raise
        if progress and self.time == t1:
            progress(t1, t1, self.stats["steps"])
        return self.time

    def _next_output(self, t):
        """The next output point after t (variable-step mode with output_interval), or None."""
        dt = self.output_interval
        if dt is None:
            return None
        t0 = self.start_time
        i = math.floor((t - t0) / dt + 1e-9) + 1
        p = t0 + i * dt
        return p if p < self.stop_time else None

    def _variable_step(self, target):
        """Step doubling: one step H against two steps H/2; the local error of the
        (first-order) co-simulation is estimated by their difference over every exchanged
        output and every recorded variable (numeric), and held below
        ``(atol + rtol*|y|) * H / (t1 - t0)`` (error per unit step), so that the errors of
        all steps add up to about the tolerance. A rejected step, or one an FMU discards (fmi2Discard
        without fmi2Terminated), is rolled back with fmi2SetFMUstate and retried with a smaller
        step. Steps land on ``target``, on the stop time, on the output points and on the
        events of the input table (a time given twice, a change of a discrete input). At
        min_step any finite error is accepted; :data:`PINNED_STEPS` such steps in a row over
        the tolerance are said once or stop the run (:meth:`_count_pinned`)."""
        lo, hi = self.min_step, self.max_step
        insts = list(self.instances.values())
        stats = self.stats
        t = self.time
        out, end = self._step_end(t, target)
        while True:
            H = min(self._H, end - t)
            if end - (t + H) < 0.5 * lo:  # no sliver before the point: stretch to it
                H = end - t
            landing = H == end - t
            at_floor = H <= lo or self._H <= lo  # no smaller step to retry with
            accepted, err, worst, small, big = self._double_step(insts, t, H, at_floor)
            factor = 2.0 if err == 0.0 else (0.25 if not math.isfinite(err) else min(2.0, max(0.2, 0.9 / err)))
            proposal = min(max(H * factor, lo), hi)
            if accepted:
                t_new = end if landing else t + H
                self.time = t_new
                stats["steps"] += 1
                # a step shortened to land on a point does not shrink the next one
                self._H = max(proposal, self._H) if landing and err <= 1.0 else proposal
                self._kept_now = self.output_interval is None or t_new == out or t_new == self.stop_time
                if self._parallel is not None:
                    self._parallel.post("settle", True, t_new, self._kept_now)
                elif self._kept_now:
                    self.recorder.add_from_scratch(t_new)
                self._count_pinned(at_floor and err > 1.0, err, worst, small, big, H, t_new)
                return
            self._H = proposal

    def _step_end(self, t, target):
        """``(out, end)``: the next output point after t (or None), and where the step from t
        must land: ``target``, that output point, or the input table's next event."""
        out = self._next_output(t)
        end = min(target, out) if out is not None else target
        event = self.input.next_event(t) if self.input is not None else None
        if event is not None and event < end:
            end = event  # land on the input table's event
        return out, end

    def _double_step(self, insts, t, H, at_floor):
        """One step H and two steps H/2 from t: ``(accepted, err, worst, small, big)``; a
        rejected step is rolled back to t (the FMU states taken at t are freed either way).
        On several workers the partitions make the trial and the error is taken here over all
        of their values (:meth:`_double_step_together`)."""
        if self._parallel is not None:
            return self._double_step_together(t, H, at_floor)
        states, group, small, big = self._trial(insts, t, H, at_floor)
        accepted, err, worst = self._judge(small, big, H, at_floor)
        self._settle(insts, states, group, t, accepted)
        return accepted, err, worst, small, big

    def _double_step_together(self, t, H, at_floor):
        """:meth:`_double_step` on several workers: every partition's trial, the error over all of
        their values in the serial run's order (so the same error, the same worst value), the
        trial settled in every partition (posted: its answer comes with the next call's)."""
        trials = self._parallel.together("trial", t, t, H, at_floor)
        small, big, discarded = {}, {}, False
        for names, s, b in trials:
            discarded = discarded or s is None
            if s is not None:
                small.update(zip(names, s))
                big.update(zip(names, b))
        self._observed = [c for c in self._parallel.columns if c in small]
        small_l = None if discarded else [small[c] for c in self._observed]
        big_l = [big[c] for c in self._observed] if not discarded else None
        accepted, err, worst = self._judge(small_l, big_l, H, at_floor)
        if not accepted:
            self._parallel.post("settle", False, t, False)
        return accepted, err, worst, small_l, big_l

    def _trial(self, insts, t, H, at_floor):
        """Step doubling's trial from t: ``(states, group, small, big)``, the FMU states (and the
        ME group's snapshot) taken at t, the values after two steps H/2 and after one step H
        (``small`` None when an FMU discarded a step); the states are freed on a failure."""
        exchange = self.exchange
        small = big = None
        states = [inst.get_state(t) for inst in insts]
        group = self._me_group.snapshot() if self._me_group is not None else None
        try:
            self._advance(insts, t, H, at_floor)
            exchange(t + H)
            big = self._observe(t + H)
            self._set_states(insts, states, group, t)
            exchange(t)
            self._advance(insts, t, H / 2, at_floor)
            exchange(t + H / 2)
            self._advance(insts, t + H / 2, H / 2, at_floor)
            exchange(t + H)
            small = self._observe(t + H)
        except _Discarded:
            small = None
        except BaseException:
            self._free_states(insts, states, t)
            raise
        return states, group, small, big

    def _judge(self, small, big, H, at_floor):
        """``(accepted, err, worst)`` of a trial; at the smallest step (or a step stretched from it
        to land on a point) any finite error is accepted."""
        if small is None:
            self.stats["discarded"] = self.stats.get("discarded", 0) + 1
            err, worst = math.inf, 0
        else:
            err, worst = _step_error(small, big, self.atol, self.rtol, H / (self.stop_time - self.start_time))
        accepted = err <= 1.0 or (at_floor and math.isfinite(err))
        if not accepted:
            self.stats["rejected"] += 1
        return accepted, err, worst

    def _settle(self, insts, states, group, t, accepted):
        """After a trial: a rejected step rolled back to t; the states taken at t freed."""
        try:
            if not accepted:
                self._set_states(insts, states, group, t)
                self.exchange(t)
        finally:
            self._free_states(insts, states, t)

    @staticmethod
    def _free_states(insts, states, t):
        for inst, st in zip(insts, states):
            with contextlib.suppress(Exception):
                inst.free_state(st, t)

    def _set_states(self, insts, states, group, t):
        """Every instance back to its FMU state taken at ``t`` (and the ME group's snapshot)."""
        for inst, st in zip(insts, states):
            inst.set_state(st, t)
        if self._me_group is not None:
            self._me_group.restored(group)

    def _advance(self, insts, t, dt, at_floor):
        """fmi2DoStep on every FMU; a discarded step (not at the floor) is :class:`_Discarded`."""
        stats = self.stats
        for inst in insts:
            status = inst.do_step(inst.handle, t, dt, 0)
            stats["do_step_calls"] += 1
            if status > Status.WARNING:
                if status == Status.DISCARD and not at_floor:
                    try:
                        inst.step_failed(status, t, dt)  # Terminated propagates
                    except CosimError:
                        raise _Discarded() from None
                inst.step_failed(status, t, dt)

    def _count_pinned(self, over, err, worst, small, big, H, t):
        """Steps in a row at min_step with the error over the tolerance: at
        :data:`PINNED_STEPS` the run says so once (``at_min_step="warn"``) or stops
        (``"stop"``: :class:`MinStepError`). ``stats["over_tolerance_at_min_step"]`` counts
        all such steps of the run."""
        if not over:
            self._pinned = None
            return
        self.stats["over_tolerance_at_min_step"] = self.stats.get("over_tolerance_at_min_step", 0) + 1
        count, first, top = self._pinned or (0, t, None)
        if top is None or err > top[0]:
            top = (err, worst, abs(small[worst] - big[worst]), H)
        count += 1
        self._pinned = (count, first, top)
        stop = self.algorithm.at_min_step == "stop"
        if count < PINNED_STEPS or (self._pin_said and not stop):
            return
        name = self._observed_names()[top[1]]
        text = (
            f"variable step pinned at min_step = {self.min_step!r}: {count} steps in a "
            f"row from t = {first!r} to {t!r} over the tolerance; the error of {name} dominates, "
            f"{top[0]:.3g} times its tolerance (one step against two half steps differ by "
            f"{top[2]:.3g}, allowed {top[2] / top[0]:.3g} for a step of {top[3]!r})"
        )
        if stop:
            comp, _, var = name.partition(".")
            raise MinStepError(
                comp, var, t, text + "; stopped (at_min_step='stop'; or loosen rtol/atol, or lower min_step)"
            )
        self._pin_said = True
        warnings.warn(
            MinStepWarning(text + "; going on, accepting steps over the tolerance (at_min_step='stop' stops instead)"),
            stacklevel=2,
        )

    def _observed_names(self):
        """The names of the values of :meth:`_observe`, in its order."""
        if self._parallel is not None:
            return self._observed  # (of the last trial on the workers)
        ex, rows = self.exchange, self.recorder
        return [c for c, typ in zip(ex.columns, ex.types) if typ != "String" and typ not in BIT_TYPES] + [
            rows.columns[col] for inst, var, col in rows.extra if var.type != "String"
        ]

    # -- access --------------------------------------------------------------------------
    def _variable(self, path, what):
        comp, name = split_path(path, what, self.resolved.components)
        rc = self.resolved.components.get(comp)
        if rc is None or name not in rc.variables:
            raise SystemDescriptionError(what, f"{path!r} is not a variable of the system")
        return comp, name, rc.variables[name]

    def get(self, path: str) -> Any:
        """The current value of ``"component.variable"`` (any variable, read from its FMU)."""
        self._running("get")
        if self._parallel is not None:
            return self._parallel.call(self._variable(path, "get")[0], "get", path)
        self._flush()
        comp, _, var = self._variable(path, "get")
        return self.instances[comp].get_value(var, self.time)

    def set(self, path: str, value: object) -> None:
        """Set an unconnected input or a tunable parameter; it holds from the current time on
        (with Gauss-Seidel the exchange at the current time is made again before the next
        step, so the value propagates through direct feedthrough at once). Connected inputs,
        inputs driven by the input table and other variables are refused by name."""
        self._running("set")
        comp, name, var = self._variable(path, f"set {path!r}")
        if self._parallel is not None:
            return self._parallel.call(comp, "set", path, value)
        connected = {(b.component, b.name) for _, b in self.resolved.connections}
        if self.input is not None and (comp, name) in self.input.targets:
            raise SystemDescriptionError(f"set {path!r}", "is driven by the input table")
        if var.causality == "input":
            if (comp, name) in connected:
                raise SystemDescriptionError(f"set {path!r}", "is a connected input (the exchange sets it)")
        elif not (var.causality == "parameter" and var.variability == "tunable"):
            raise SystemDescriptionError(
                f"set {path!r}", f"is a {var.variability} {var.causality}, neither an input nor a tunable parameter"
            )
        value = convert_value(
            var, value, f"set {path!r}", self.resolved.components[comp].model_description, path
        )  # before any FMU sees it
        self.instances[comp].set_value(var, value, self.time)
        self._dirty = True

    # -- states --------------------------------------------------------------------------
    def save_state(self) -> "SimulationState":
        """The state at the current communication point: every component's FMU state
        (fmi2GetFMUstate) and the master's. Refused by name when an FMU cannot."""
        self._running("save_state")
        if self._parallel is not None:
            return self._parallel.save_state(getattr(self, "_H", 0.0), self.stats["steps"])
        for name, rc in self.resolved.components.items():
            if not _interface(rc).canGetAndSetFMUstate:
                raise SystemDescriptionError(
                    f"component {name!r}", f"cannot get and set its FMU state (canGetAndSetFMUstate is false{_as(rc)})"
                )
        self._flush()
        rows = self.recorder
        if self.variable_step:
            row = tuple(self.exchange.scratch[: self.exchange.width].tolist())
        else:
            r, _ = self._row_now()
            w = rows.row_bytes // _DOUBLE
            row = tuple(self._block[r * w + 1 : r * w + 1 + self.exchange.width])
        states = []
        try:
            for name, inst in self.instances.items():
                states.append((name, inst.get_state(self.time)))
        except BaseException:
            for name, s in states:
                with contextlib.suppress(Exception):
                    self.instances[name].free_state(s, self.time)
            raise
        state = SimulationState(
            self.time,
            self._k,
            rows.mark(),
            tuple(states),
            row,
            tuple(self.exchange.strings.items()),
            getattr(self, "_H", 0.0),
            self.stats["steps"],
            self._row_now()[1],
            id(self),
            self._me_group.snapshot() if self._me_group is not None else None,
        )
        self._saved.append(state)
        return state

    def restore_state(self, state: "SimulationState") -> None:
        """Go back to a state of :meth:`save_state`: every FMU state (fmi2SetFMUstate), the
        time, the recorded rows of that point's timeline (later rows are dropped; a state saved
        later than one restored before gets its own rows back): the rows after a restore are
        those of an uninterrupted run through that state."""
        if self._parallel is not None:
            self._running("restore_state")
            self._parallel.restore_state(state)
            self.time, self._H, self.stats["steps"] = self._parallel.time, state.next_step, state.steps
            return
        if not isinstance(state, SimulationState) or state.owner != id(self):
            raise SystemDescriptionError("restore_state", "takes a state saved by this simulation")
        self._running("restore_state")
        for name, s in state.fmu_states:
            self.instances[name].set_state(s, state.time)
        if self._me_group is not None:
            self._me_group.restored(state.me_group)
        rows = self.recorder
        rows.restore(state.rows)
        self.time, self._k, self._H = state.time, state.step_index, state.next_step
        self.stats["steps"] = state.steps
        self.exchange.strings.clear()
        self.exchange.strings.update(state.strings)
        self._dirty = False
        if self.variable_step:
            self.exchange.scratch[: self.exchange.width] = state.row
            self._kept_now = state.kept
        else:
            r, _ = self._row_now()
            w = rows.row_bytes // _DOUBLE
            self._block[r * w + 1 : r * w + 1 + self.exchange.width] = state.row

    # -- results -------------------------------------------------------------------------
    def result(self, status: str | None = None, message: str | None = None) -> Result:
        """A :class:`cosim.Result` with the rows recorded so far."""
        self._check_thread("result")
        if self._parallel is not None:
            return self._partitioned_result(status, message)
        if self._state == "running":
            self._flush()
        values = self.recorder.values() if self.recorder is not None else empty_values()
        if self._saved or (self._state == "running" and self.time < self.stop_time):
            values = values.copy()  # later steps or a restore_state rewrite the rows
        stats: dict[str, Any] = dict(self.stats)
        if self._wall is not None:
            stats["wall_time"] = _time.perf_counter() - self._wall
        add_loop_stats(stats, self.exchange)
        events = sum(getattr(inst, "events", 0) for inst in self.instances.values())
        events += self._me_group.events if getattr(self, "_me_group", None) is not None else 0
        if events:
            stats["events"] = events  # handled by the master: FMI 3.0 event mode, ME components
        early = self._early.count if getattr(self, "_early", None) is not None else 0
        if early:
            stats["early_returns"] = early
        if message is None:
            message = f"simulated {self.start_time!r} to {self.time!r} in {self.stats['steps']} steps"
            if events:
                message += f", {events} events handled by the master"
            if early:
                message += f", {early} early returns"
            if self._workers_note:
                message += f" ({self._workers_note})"
        return Result(values, self._status(status), message, stats, self.settings)

    def _status(self, status):
        if status is not None:
            return status
        if self.time >= self.stop_time and self._state == "running":
            return "complete"
        return {"failed": "incomplete", "terminated": "terminated"}.get(self._state, "running")

    def _partitioned_result(self, status, message):
        """:meth:`result` of a run on several workers: the partitions' rows side by side."""
        parallel = self._parallel
        if self._state not in ("closed", "created"):
            parallel.fetch()
        stats = parallel.stats()
        stats.update((k, v) for k, v in self.stats.items() if k not in ("do_step_calls",))
        if self._wall is not None:
            stats["wall_time"] = _time.perf_counter() - self._wall
        if message is None:
            message = f"simulated {self.start_time!r} to {self.time!r} in {stats['steps']} steps"
            message += f" on {stats['workers']} workers"
            if stats.get("events"):
                message += f", {stats['events']} events handled by the master"
            if self._workers_note:
                message += f" ({self._workers_note})"
        return Result(parallel.values(), self._status(status), message, stats, self.settings)


def _early_returners(resolved, run, wanted):
    """The FMI 3.0 co-simulation components instantiated with earlyReturnAllowed: those that
    declare canReturnEarlyAfterIntermediateUpdate and run in this process (an isolated FMU
    never returns early), in fixed-step runs that take early returns (``wanted``); more than
    one only when all of them can get and set FMU states (the others are rolled back to the
    step's start when one returns earlier), else the first of them."""
    if not wanted:
        return []
    names = []
    for name, rc in resolved.components.items():
        cs = rc.model_description.coSimulation
        if (
            rc.implementation != "ModelExchange"
            and not _isolated(run, rc)
            and cs is not None
            and getattr(cs, "canReturnEarlyAfterIntermediateUpdate", False)
        ):
            names.append(name)
    states = all(resolved.components[n].model_description.coSimulation.canGetAndSetFMUstate for n in names)
    return names if len(names) <= 1 or states else names[:1]


def _last_row(end, exchange, instances, rows, check_finite):
    """Issue 19 item 6: when an FMU ends the simulation in the step from ``end.time`` and its
    last successful time is the end of that step, record the row at that time, as fmpy and the
    Reference FMUs' own results do (Stair: counter 10 at t = 9). The components after it in
    the step order have not made that step yet: they make it first (one failing or ending
    too: no row). The exchange of that row sets no input of the terminating FMU (after a
    terminating doStep FMI allows getting values only); with an algebraic loop no row is
    recorded. A failure while reading the row drops it (the run stays "terminated")."""
    if end.step_size is None:
        return False
    t_end = end.time + end.step_size
    if abs(end.last_successful_time - t_end) > 1e-9 * max(1.0, abs(t_end)):
        return False  # it stopped inside the step: no common time
    names = list(instances)
    later = [] if getattr(end, "all_stepped", False) else names[names.index(end.component) + 1 :]
    for name in later:  # (after an early return's synchronization every one has: cosim.early_return)
        inst = instances[name]
        if inst.do_step(inst.handle, end.time, end.step_size, 1) > Status.WARNING:
            return False
    r = rows.count[0]
    try:
        if not exchange.final(end.last_successful_time, rows.row_address(r), instances[end.component]):
            return False
        if check_finite:
            values = rows.block[r, 1 : 1 + exchange.width].tolist()
            if nonfinite_error(exchange, values, end.last_successful_time) is not None:
                return False
        rows.add_row(end.last_successful_time, r)
    except CosimError:
        rows.truncate(r)
        return False
    return True


class _Discarded(Exception):
    pass


def _step_error(small, big, atol, rtol, share):
    """Step doubling's error of one step: the largest ``|a - b| / ((atol + rtol*|y|)*share)``
    over the observed values (``share``: the step's part of the run), and the index of that
    value."""
    err, worst = 0.0, 0
    for j, (a, b) in enumerate(zip(small, big)):
        e = abs(a - b) / ((atol + rtol * max(abs(a), abs(b))) * share)
        if e > err:
            err, worst = e, j
    return err, worst


def _with_steps(progress):
    """``progress`` as ``f(t, stop, steps)``: a callable that takes ``steps`` gets it as a
    keyword, any other ``progress(t, stop)``."""
    if progress is None:
        return None
    try:
        takes = "steps" in inspect.signature(progress).parameters
    except (TypeError, ValueError):  # a builtin without a signature
        takes = False
    if takes:
        return lambda t, stop, steps: progress(t, stop, steps=steps)
    return lambda t, stop, steps: progress(t, stop)


def _output_every(output_interval, h, variable_step):
    """``(every, interval)``: a fixed-step run records every ``every`` steps (``output_interval``
    a multiple of ``h``); ``interval`` the output interval asked for (None: every step)."""
    every, interval = 1, None
    if output_interval is not None:
        if not (isinstance(output_interval, (int, float)) and math.isfinite(output_interval) and output_interval > 0):
            raise SystemDescriptionError("output_interval", f"{output_interval!r} must be > 0")
        interval = float(output_interval)
        if not variable_step:
            every = round(output_interval / h)
            if every < 1 or abs(every * h - output_interval) > 1e-9 * output_interval:
                raise SystemDescriptionError(
                    "output_interval", f"{output_interval!r} is not a multiple of the step size {h!r}"
                )
    return every, interval


def _step_bounds(resolved, rtol, atol, min_step, max_step, default_tolerances):
    """``(min_step, max_step)`` of a variable-step run, checked with the tolerances; every FMU
    must get and set its state."""
    t0, t1 = resolved.start_time, resolved.stop_time
    hi = max_step if max_step is not None else (t1 - t0)
    lo = min_step
    if lo is None:
        # with the default tolerances, the fixed step when there is one (never more
        # steps than it); with tolerances asked for, 1e-9 of the run
        lo = resolved.step_size if default_tolerances and resolved.step_size is not None else (t1 - t0) * 1e-9
        if isinstance(hi, (int, float)) and 0 < hi < lo:
            lo = hi
    for name, v in (("rtol", rtol), ("atol", atol), ("min_step", lo), ("max_step", hi)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise SystemDescriptionError(name, f"{v!r} must be a finite number > 0")
    if lo > hi:
        raise SystemDescriptionError("min_step", f"{lo!r} is larger than max_step {hi!r}")
    for rc in resolved.components.values():
        if not _interface(rc).canGetAndSetFMUstate:
            raise SystemDescriptionError(
                f"component {rc.name!r}", f"cannot get and set its FMU state{_as(rc)}, which variable-step mode needs"
            )
    return lo, hi


def _isolated(run, rc):
    return (run.isolation or rc.isolation) == "process"


def _check_isolation(run, resolved):
    """Isolation is for co-simulation components (Model Exchange ones are one ODE in this process)."""
    for name, rc in resolved.components.items():
        if _isolated(run, rc) and rc.implementation == "ModelExchange":
            raise SystemDescriptionError(
                f"component {name!r}",
                "runs as Model Exchange: isolation='process' is for co-simulation components (the Model "
                "Exchange components are integrated as one ODE in the master's process)",
                "isolation=None for it, or implementation='CoSimulation'",
            )
    if run.call_timeout != CALL_TIMEOUT and not any(_isolated(run, rc) for rc in resolved.components.values()):
        raise SystemDescriptionError(
            "call_timeout",
            f"{run.call_timeout!r}: no component runs isolated, so it would not be applied",
            "isolation='process' with it, or leave it out",
        )


def _check_me_tolerances(run, resolved):
    """The Model Exchange solver's tolerances only where there is an ME component to apply them."""
    if any(rc.implementation == "ModelExchange" for rc in resolved.components.values()):
        return
    for name in ("me_rtol", "me_atol"):
        if getattr(run, name) is not None:
            raise SystemDescriptionError(
                name, "is the Model Exchange solver's: this system has no Model Exchange component to apply it to"
            )


def _or(value, default):
    return default if value is None else value


def _interface(rc):
    """The modelDescription element of the interface a resolved component runs with."""
    md = rc.model_description
    return md.modelExchange if rc.implementation == "ModelExchange" else md.coSimulation


def _as(rc):
    return " as Model Exchange" if rc.implementation == "ModelExchange" else ""


def _check_budget(t0, t1, h, every, width, max_memory):
    """Refuse a fixed-step run whose recorded block (a row every ``every`` steps of ``width``
    values) would be over ``max_memory``."""
    n = grid_steps(t0, t1, h)
    rows = n // every + 2 if math.isfinite(n) else math.inf
    need = rows * (width + 1) * 8  # the recorded block; no per-step objects
    if not need <= max_memory:
        raise SystemDescriptionError(
            "experiment",
            f"{n} steps of {h!r} from {t0!r} to {t1!r}, {rows} recorded rows of "
            f"{width} values need about {need / 2**20:.0f} MiB, over the budget of "
            f"{max_memory / 2**20:.0f} MiB",
            "a larger step_size or output_interval, or max_memory=",
        )


__all__ = ["Simulation", "SimulationState"]
