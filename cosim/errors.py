"""Exception classes of the master, and the status an FMI call returns."""

from collections.abc import Iterable
from enum import IntEnum
from typing import Any


class Status(IntEnum):
    """What an FMI call returns: fmi2Status and fmi3Status have the same five values (FMI 2.0's
    fmi2Pending, 5, is not used by co-simulation without asynchronous steps). A status above
    WARNING is a failure."""

    OK = 0
    WARNING = 1
    DISCARD = 2
    ERROR = 3
    FATAL = 4


class SystemDescriptionError(ValueError):
    """A bad system description or experiment setting, found before any FMU is instantiated.

    Attributes
    ----------
    element : str
        The element at fault, e.g. ``"connection controller.u -> reactor.x"``.
    """

    def __init__(self, element: str, problem: str, valid: str = "") -> None:
        self.element = element
        msg = f"{element}: {problem}"
        if valid:
            msg += f" ({valid})"
        super().__init__(msg)


class CosimError(RuntimeError):
    """A failing FMI call during a co-simulation.

    Attributes
    ----------
    component, function : str
        The component (instance name) and the FMI function that failed.
    status : Status or int
        The status it returned (:class:`Status`: DISCARD, ERROR, FATAL), or ERROR for a failure
        of the master's own (a value not finite, a loop that does not converge, an FMU that
        cannot be extracted or loaded).
    time : float
        The communication point at which it failed.
    log : list of str
        The FMU's log messages up to the failure.
    result : cosim.results.Result or None
        The rows computed before the failure (status ``"incomplete"``).
    """

    def __init__(
        self,
        component: str,
        function: str,
        status: "Status | int",
        time: float,
        log: Iterable[str] = (),
        detail: str = "",
    ) -> None:
        self.component = component
        self.function = function
        self.detail = detail
        if isinstance(status, int) and not isinstance(status, Status):
            try:
                status = Status(status)
            except ValueError:  # not an FMI status (e.g. fmi2Pending): kept as given
                pass
        self.status = status
        self.time = time
        self.log = list(log)
        self.result: Any = None  # a cosim.results.Result (not imported here: numpy)
        label = status.name.lower() if isinstance(status, Status) else ("pending" if status == 5 else status)
        msg = f"{component}: {function} failed with status {status} ({label}) at t = {time!r}"
        if detail:
            msg += f": {detail}"
        if self.log:
            msg += "; FMU log: " + " | ".join(self.log[-5:])
        super().__init__(msg)

    def __reduce__(self) -> tuple:  # pickled (from an isolated FMU's process) with its fields
        return type(self), (self.component, self.function, self.status, self.time, self.log, self.detail)


class ProcessEnded(CosimError):
    """An isolated FMU's process died in a call (a signal, an exit) or was killed because it did
    not answer (:mod:`cosim.isolation`): the FMU's own failure, contained."""


class AlgebraicLoopError(CosimError):
    """A loop of direct feedthrough whose fixed-point iteration did not converge."""


class Terminated(Exception):
    """Raised inside the master when an FMU ends the simulation itself (FMI 2.0: fmi2DoStep
    returned fmi2Discard and fmi2GetBooleanStatus(fmi2Terminated) is true; FMI 3.0: fmi3DoStep
    set terminateSimulation); :func:`cosim.simulate` turns it into a result with status
    ``"terminated"``. ``step_size`` is the size of the step that ended it (from ``time``)."""

    def __init__(
        self,
        component: str,
        time: float,
        last_successful_time: float,
        log: Iterable[str] = (),
        step_size: float | None = None,
        how: str = "fmi2Discard with fmi2Terminated",
    ) -> None:
        self.component = component
        self.time = time
        self.last_successful_time = last_successful_time
        self.step_size = step_size
        self.how = how
        self.log = list(log)
        msg = (
            f"{component} terminated the simulation in the step from t = {time!r} "
            f"({how}; last successful time {last_successful_time!r})"
        )
        if self.log:
            msg += "; FMU log: " + " | ".join(self.log[-3:])
        super().__init__(msg)

    def __reduce__(self) -> tuple:
        return type(self), (
            self.component,
            self.time,
            self.last_successful_time,
            self.log,
            self.step_size,
            self.how,
        )


class ArchiveError(SystemDescriptionError):
    """An archive (an ``.fmu``, an ``.ssp``, an FMU inside an ``.ssp``) refused before or while it
    is read: over a limit of :class:`cosim.files.ArchiveLimits` (``limit`` is the keyword that
    raises it, ``value`` the limit it reached), a name that is both a file and a folder, a
    damaged entry.

    Attributes
    ----------
    archive : str
        The archive's file name.
    entry : str or None
        The entry at fault (None: the archive as a whole).
    limit : str or None
        ``"max_entry_bytes"``, ``"max_extract_bytes"`` or ``"max_entries"``.
    value : int or None
        That limit's value.
    """

    def __init__(
        self,
        archive: str,
        entry: str | None,
        problem: str,
        valid: str = "",
        limit: str | None = None,
        value: int | None = None,
    ) -> None:
        self.archive, self.entry, self.limit, self.value = archive, entry, limit, value
        super().__init__(archive if entry is None else f"{archive}: entry {entry!r}", problem, valid)
        self.element = archive


class InvalidValueError(SystemDescriptionError):
    """A value refused for a variable (a start value, ``Simulation.set``) or for an argument of
    the stepping API (``advance_to``'s time), before any FMU sees it.

    Attributes
    ----------
    variable : str
        The variable or argument, e.g. ``"controller.w2d"`` or ``"t"``.
    value : object
        The value as it was given.
    """

    def __init__(self, element: str, variable: str, value: object, problem: str, valid: str = "") -> None:
        self.variable, self.value = variable, value
        super().__init__(element, problem, valid)


class ThreadError(SystemDescriptionError):
    """A :class:`cosim.Simulation` used from a thread other than the one that initialized it
    (one thread per Simulation: its FMU instances and rows are not shared between threads).

    Attributes
    ----------
    owner, caller : str
        The names of the thread that owns the simulation and of the one that called.
    """

    def __init__(self, what: str, owner: str, caller: str) -> None:
        self.owner, self.caller = owner, caller
        super().__init__(
            what,
            f"called from thread {caller!r}, but the simulation belongs to thread {owner!r}, which initialized it",
            "one thread per Simulation: make and step a Simulation in each thread",
        )


class MinStepWarning(UserWarning):
    """Variable-step mode: the step has been pinned at min_step with the error over the
    tolerance for :data:`cosim.simulation.PINNED_STEPS` steps in a row (said once per run,
    with ``at_min_step="warn"``, the default; the run goes on)."""


class MinStepError(CosimError):
    """Variable-step mode with ``at_min_step="stop"``: the step has been pinned at min_step
    with the error over the tolerance for :data:`cosim.simulation.PINNED_STEPS` steps in a
    row. ``component`` and ``variable`` name the value whose error dominates; ``time`` is the
    communication point reached; ``result`` holds the rows up to it."""

    def __init__(self, component: str, variable: str, time: float, text: str) -> None:
        RuntimeError.__init__(self, text)
        self.component, self.variable = component, variable
        self.function, self.time = "variable step", time
        self.status: Status | int = Status.ERROR
        self.log: list[str] = []
        self.result = None
