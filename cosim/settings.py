"""A run's settings as typed values, written once (issue 28 item 1), after libcosim's
``fixed_step_algorithm_params`` / ``ecco_algorithm_params``:

* :class:`RunSettings`: the experiment (start, stop, step), the start values, what is recorded
  and how often, the input signals and the limits (finiteness check, memory budget);
* the algorithm: :class:`FixedStep` (the coupling method and the fixed-point iteration of
  algebraic loops) or :class:`VariableStep` (the same, plus step doubling's tolerances and step
  bounds).

Each is a frozen record whose defaults are written here and nowhere else, checked when made
(:class:`SystemDescriptionError` naming the field, the messages of the keyword checks in
:mod:`cosim.arguments`). :func:`cosim.simulate`, :class:`cosim.Simulation`, the run of a system
without FMUs, both command lines and the application build them; ``simulate(**keywords)`` is
a thin form of them: :func:`check_run` turns the keywords into the two records, once.
"""

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from .arguments import (
    boolean,
    check_output_path,
    check_path,
    check_parameters,
    check_record,
    integer,
    real,
    refuse,
    show,
)
from .schedule import METHODS

WORKER_KINDS = ("process", "thread")  # where a run's other partitions run (RunSettings.worker_kind)
ISOLATIONS = ("process",)  # where a component's FMU may run besides this process (cosim.isolation)
CALL_TIMEOUT = 600.0  # seconds an isolated FMU's call may take (RunSettings.call_timeout)

MAX_MEMORY = 4 * 1024**3  # default budget (bytes) for the recorded rows and the time grid

# Variable-step defaults (issue 19 item 9), the error held per unit step of the run, so that the
# errors of all steps add up to about the tolerance; with these (no rtol, no atol given) min_step
# defaults to the system's step, so that a default variable-step run never takes more steps than
# the fixed-step default. WHERE THEY COME FROM: tuned on the CSTR paper's case 2 (10 s; 695 steps,
# error 5.8e-4 against the closed form, where the fixed h = 1e-3 takes 10,000 steps for 1.16e-3).
# Measured again on generic systems (`python tests/support/variable_step_defaults.py`, docs/master.md),
# rtol = atol in {0.03, 1e-2, 3e-3, 1e-3, 1e-4}, and kept:
# * Dahlquist x' = -x as a loop of two FMUs (the fixtures Integrator, Gain), 10 s, against exp(-t):
#   with min_step free the error is about tol/10 and the steps about 2/tol (0.03: 72 steps,
#   error 2.9e-3; 1e-2: 201, 1.0e-3; 1e-3: 1,936, 1.0e-4); with min_step the system's step, as
#   the defaults take it, 0.03 is the tightest tolerance that is not pinned there at h = 0.01
#   (72 steps, 2.9e-3, against the fixed step's 1,000 steps, 1.85e-3; 1e-2 and below pin 42 to
#   551 steps at min_step for at most 3.2x less error) and at h = 0.1 every tolerance gives the
#   same error (9.4e-3, the fixed step's 1.92e-2) with 20 to 77 steps pinned: a tighter default
#   would warn more and gain nothing;
# * the Reference FMUs (Dahlquist, VanDerPol, BouncingBall, FMI 2.0 and 3.0) run alone take the
#   same steps (7, 11, 9, none rejected) with the same error at every tolerance (Dahlquist 0.0183
#   against exp(-t), the others within 1.3e-15 of their CSVs): they integrate with a fixed
#   internal step, so step doubling sees no error to control.
# The CSTR application passes its 0.03 explicitly (cstr_cosim.bench.CASE2_TOLERANCE), so that a
# change of these defaults does not change its numbers.
VARIABLE_RTOL = 0.03
VARIABLE_ATOL = 0.03
AT_MIN_STEP = ("warn", "stop")  # variable step pinned at min_step: say so once and go on, or stop


@dataclass(frozen=True, slots=True)
class RunSettings:
    """What is run: ``start_time``, ``stop_time``, ``step_size`` (None: the system's default
    experiment; the step is the first one in variable-step mode), ``parameters``
    (``{"component.variable": value}`` start values after the system's own), ``output_interval``
    (None: every step), ``record`` (extra variables, a tuple), ``input`` (fmpy's structured
    array of input signals; not compared), ``check_finite`` (a non-finite exchanged value stops
    the run), ``max_memory`` (bytes the recorded rows may take), ``event_mode`` (an FMI 3.0
    co-simulation FMU that declares hasEventMode is instantiated with eventModeUsed and its
    events are handled by the master; False: the FMU handles them inside its steps) and
    ``early_return`` (one that declares canReturnEarlyAfterIntermediateUpdate is instantiated
    with earlyReturnAllowed in fixed-step runs: when it returns early, every component is
    brought to that time, the outputs exchanged there, and the step goes on; False: never),
    ``me_rtol``, ``me_atol`` (the Model Exchange solver's tolerances, CVODE; None: 1e-8 and
    1e-10 times each state's nominal, :data:`cosim.cvode.ME_RTOL`, ``ME_ATOL``; refused for a
    system without Model Exchange components, where they would not be applied), ``isolation``
    ("process": every component's FMU in a process of its own, as ``Component(isolation=...)``
    does for one; :mod:`cosim.isolation`) and ``call_timeout`` (seconds an isolated FMU's call
    may take before its process is killed, default 600) and ``workers`` (processes that step the
    system's connected groups at the same time, this one included; 1: all in this process;
    :mod:`cosim.parallel`) and ``worker_kind`` (where the other processes' partitions run:
    "process", each in a worker process; "thread", each in a thread of this process - for native
    FMUs, whose calls release the GIL; a pythonfmu FMU holds it)."""

    start_time: float | None = None
    stop_time: float | None = None
    step_size: float | None = None
    parameters: Mapping[str, Any] | None = None
    output_interval: float | None = None
    record: tuple = ()
    input: object = field(default=None, compare=False)
    check_finite: bool = True
    max_memory: int = MAX_MEMORY
    event_mode: bool = True
    early_return: bool = True
    me_rtol: float | None = None
    me_atol: float | None = None
    isolation: str | None = None
    call_timeout: float = CALL_TIMEOUT
    workers: int = 1
    worker_kind: str = "process"

    def __post_init__(self):
        # the experiment: numbers here, their ranges (finite, stop after start, step > 0) checked
        # by cosim.system.check with the system's own defaults ("experiment: step size ...")
        for name in ("start_time", "stop_time", "step_size"):
            real(name, getattr(self, name), finite=False)
        check_parameters(self.parameters)
        real("output_interval", self.output_interval, positive=True)
        check_record(self.record)
        object.__setattr__(self, "record", tuple(self.record))
        object.__setattr__(self, "check_finite", boolean("check_finite", self.check_finite))  # a numpy bool too
        integer("max_memory", self.max_memory, minimum=1)
        object.__setattr__(self, "event_mode", boolean("event_mode", self.event_mode))
        object.__setattr__(self, "early_return", boolean("early_return", self.early_return))
        if self.isolation is not None and self.isolation not in ISOLATIONS:
            refuse("isolation", self.isolation, "'process' (every component in a process of its own) or None")
        real("call_timeout", self.call_timeout, positive=True, optional=False)
        integer("workers", self.workers, minimum=1)
        if not isinstance(self.worker_kind, str) or self.worker_kind not in WORKER_KINDS:
            refuse("worker_kind", self.worker_kind, "'process' or 'thread'")
        if self.worker_kind == "thread" and self.workers == 1:
            refuse(
                "worker_kind",
                self.worker_kind,
                "workers > 1 with it, or leave it out",
                "'thread' with workers=1 would not be applied",
            )
        for name in ("me_rtol", "me_atol"):
            value = getattr(self, name)
            real(name, value, positive=True)
            if value is not None and not value < 1.0:
                refuse(name, value, "a tolerance in (0, 1)")
        # input: checked by cosim.inputs.InputTable (a numpy structured array)


@dataclass(frozen=True, slots=True)
class Coupling:
    """What both algorithms share: ``method`` "gauss-seidel" (outputs propagated in dependency
    order at every communication point) or "jacobi" (all outputs read before any input is set),
    and the fixed-point iteration of algebraic loops (``loop_tolerance``, ``max_loop_iterations``)."""

    method: str = "gauss-seidel"
    loop_tolerance: float = 1e-12
    max_loop_iterations: int = 100

    def _check_method(self):
        if not isinstance(self.method, str) or self.method not in METHODS:
            refuse(
                "method", self.method, "one of " + ", ".join(map(repr, METHODS)), f"{show(self.method)} is not a method"
            )

    def _check_loop(self):
        real("loop_tolerance", self.loop_tolerance, positive=True, optional=False)
        integer("max_loop_iterations", self.max_loop_iterations, minimum=1)


@dataclass(frozen=True, slots=True)
class FixedStep(Coupling):
    """The fixed-step algorithm (libcosim's ``fixed_step_algorithm``): the run's step size,
    :class:`Coupling`'s method and loop settings."""

    variable_step = False

    def __post_init__(self):
        self._check_method()
        self._check_loop()


@dataclass(frozen=True, slots=True)
class VariableStep(Coupling):
    """The variable-step algorithm (step doubling with rollback through fmi2Get/SetFMUstate):
    :class:`Coupling`'s method and loop settings, the tolerances ``rtol``, ``atol`` (None:
    :data:`VARIABLE_RTOL`, :data:`VARIABLE_ATOL`), the step bounds ``min_step`` (None: the
    system's step when neither tolerance is given, else 1e-9 of the run) and ``max_step``
    (None: the run), and ``at_min_step`` ("warn" or "stop": a step pinned at min_step over the
    tolerance)."""

    rtol: float | None = None
    atol: float | None = None
    min_step: float | None = None
    max_step: float | None = None
    at_min_step: str = "warn"

    variable_step = True

    def __post_init__(self):
        self._check_method()
        for name in ("rtol", "atol", "min_step", "max_step"):
            real(name, getattr(self, name), positive=True)
        if not isinstance(self.at_min_step, str) or self.at_min_step not in AT_MIN_STEP:
            refuse(
                "at_min_step",
                self.at_min_step,
                "one of " + ", ".join(map(repr, AT_MIN_STEP)),
                f"{show(self.at_min_step)} is not a choice",
            )
        self._check_loop()

    @property
    def default_tolerances(self):
        """Neither tolerance given (then min_step defaults to the system's step)."""
        return self.rtol is None and self.atol is None

    def tolerances(self):
        """``(rtol, atol)`` with the defaults filled in."""
        return (VARIABLE_RTOL if self.rtol is None else self.rtol, VARIABLE_ATOL if self.atol is None else self.atol)


RUN_FIELDS = tuple(f.name for f in fields(RunSettings))
FIXED_FIELDS = tuple(f.name for f in fields(Coupling))
VARIABLE_FIELDS = tuple(f.name for f in fields(VariableStep) if f.name not in FIXED_FIELDS)
KEYWORDS = RUN_FIELDS + ("variable_step",) + FIXED_FIELDS + VARIABLE_FIELDS


def settings(run=None, algorithm=None, **keywords):
    """``(run, algorithm)`` from records, keywords, or both (a record's own fields as keywords
    beside it are refused): the keyword form of :func:`cosim.simulate` and :class:`cosim.Simulation`.
    ``variable_step=True`` (or a VariableStep) picks the variable-step algorithm; its keywords
    (rtol, atol, min_step, max_step, at_min_step) given without it would not be applied, so they
    are refused by name."""
    unknown = [k for k in keywords if k not in KEYWORDS]
    if unknown:
        raise TypeError(f"unexpected keyword argument {unknown[0]!r}")
    run = _record_of("run", RunSettings, run, {k: keywords[k] for k in RUN_FIELDS if k in keywords})
    algorithm_keywords = {k: v for k, v in keywords.items() if k not in RUN_FIELDS}
    if algorithm is not None:
        if not isinstance(algorithm, Coupling):
            refuse("algorithm", algorithm, "a cosim.FixedStep or cosim.VariableStep")
        if algorithm_keywords:
            raise _both("algorithm", algorithm_keywords)
        return run, algorithm
    variable = boolean("variable_step", algorithm_keywords.pop("variable_step", False))
    if variable:
        return run, VariableStep(**algorithm_keywords)
    unused = [k for k in VARIABLE_FIELDS if k in algorithm_keywords]
    if unused:
        from .errors import SystemDescriptionError

        VariableStep(**algorithm_keywords)  # a bad value is named as such first

        raise SystemDescriptionError(
            unused[0],
            "is a setting of the variable-step mode: without variable_step=True it would not be applied",
            "variable_step=True, or leave it out",
        )
    return run, FixedStep(**algorithm_keywords)


def _record_of(name, cls, record, keywords):
    if record is None:
        return cls(**keywords)
    if not isinstance(record, cls):
        refuse(name, record, f"a cosim.{cls.__name__}")
    if keywords:
        raise _both(name, keywords)
    return record


def _both(name, keywords):
    from .errors import SystemDescriptionError

    return SystemDescriptionError(
        name, f"given with its own keywords ({', '.join(keywords)})", f"either {name}= or the keywords"
    )


_NO = object()


def check_run(*, output_file=_NO, progress=None, **keywords):
    """The one check of :func:`cosim.simulate`'s and :class:`cosim.Simulation`'s settings:
    ``(run, algorithm)`` (:func:`settings`), then the output file (writable, before any run) and
    the progress callback; the system-dependent checks follow in :func:`cosim.system.check`."""
    run, algorithm = settings(**keywords)
    if output_file is not _NO and check_path("output_file", output_file, optional=True) is not None:
        check_output_path(output_file)
    if progress is not None and not callable(progress):
        refuse("progress", progress, "a callable progress(t, stop_time), or None")
    return run, algorithm


__all__ = [
    "RunSettings",
    "FixedStep",
    "VariableStep",
    "check_run",
    "settings",
    "MAX_MEMORY",
    "VARIABLE_RTOL",
    "VARIABLE_ATOL",
]
