"""The FMI rules where no C guard is in front of pythonfmu's binary (bundled into every FMU).

On Linux the guard (guard/fmi_guard.c for FMI 2.0, guard/fmi3_guard.c for FMI 3.0) turns an
error the model logged into Error and enforces the state machine, causality, variability, types
and ranges. It is built for Linux only; elsewhere (Windows), and on Linux when a host loads
pythonfmu's binary itself, nothing stands between the host and pythonfmu 0.7.0 / pythonfmu3
0.3.4, which can return OK, Discard (do_step returning False) or, for any Python exception,
Fatal, but never Error. There the Python layer checks the same rules itself and raises
:class:`Refused` for every refusal, so the host sees Fatal (the message logged as
logStatusError first), never OK. The version's entry points come from :func:`entry_points`.
"""

import math
import os
import sys


class Refused(RuntimeError):
    """A refused call without the guard in front: pythonfmu turns it into Fatal."""


def guard_in_front(resources, binaries="linux64"):
    """Whether this FMU's own guard is the library the host loaded: on Linux both
    ``binaries/<binaries>/<id>.so`` (linux64 for FMI 2.0, x86_64-linux for FMI 3.0) and the
    ``<id>.pythonfmu.so`` beside it (which only the guard loads) are mapped into this process.
    Nowhere else is there a guard. When it cannot be told (no /proc), the answer is False:
    refusals are then loud (Fatal), never silent."""
    if not sys.platform.startswith("linux") or not resources:
        return False
    folder = os.path.realpath(os.path.join(resources, os.pardir, "binaries", binaries)) + os.sep
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            mapped = {
                p[5].rstrip("\n")
                for p in (line.split(None, 5) for line in f if folder in line)
                if len(p) == 6 and p[5].startswith(folder)
            }
    except OSError:
        return False
    suffix = ".pythonfmu.so"
    return any(p.endswith(suffix) and p[: -len(suffix)] + ".so" in mapped for p in mapped)


# -- which variable may be set when: the one statement of the rule -------------------------
# Used here (no guard in front) and by the build, which writes each variable's rule numbers
# into resources/fmi_guard.txt with these texts for the C guard: the two can never disagree.
SET_RULES = (
    "",  # 0: settable
    "an output or calculated value: never set",
    "a constant",
    "a fixed parameter: settable only before the exit from initialization mode",
    "not settable in step mode",
    "not settable (no start value)",
)


def default_initial(causality, has_start):
    """FMI 2.0's ``initial`` of a variable that declares none."""
    if causality in ("parameter", "local") and has_start:
        return "exact"
    return "calculated" if causality in ("output", "calculatedParameter", "local") else ""


def set_rule(causality, variability, initial, step_mode):
    """The number in :data:`SET_RULES` of the rule that refuses setting a variable of this
    causality, variability and initial before step mode (instantiated, initialization mode)
    or in step mode; 0 when it may be set."""
    if causality in ("output", "calculatedParameter", "independent"):
        return 1
    if variability == "constant":
        return 2
    if step_mode:
        if causality == "input" or (causality == "parameter" and variability == "tunable"):
            return 0
        return 3 if causality == "parameter" else 4
    return 0 if causality == "input" or initial in ("exact", "approx") else 5


def outside_range(name, value, bounds):
    """ "NAME = VALUE is outside [MIN, MAX]" when a number is outside the declared ``(min, max)``
    of a variable (None: unbounded), else "": the range rule of fmiXSet* (the guards apply the
    same bounds, written into fmi_guard.txt by the build) and of restored FMU states."""
    lo, hi = bounds
    if isinstance(value, (int, float)) and ((lo is not None and value < lo) or (hi is not None and value > hi)):
        lo = -math.inf if lo is None else lo
        hi = math.inf if hi is None else hi
        return f"{name} = {value!r} is outside [{lo}, {hi}]"
    return ""


def tolerance_ok(tolerance):
    """The experiment's tolerance rule (fmi2SetupExperiment, fmi3EnterInitializationMode, as the
    guards check it): undefined (None) or a number in (0, 1)."""
    return tolerance is None or (
        isinstance(tolerance, (int, float)) and not isinstance(tolerance, bool) and 0.0 < tolerance < 1.0
    )


INSTANTIATED, INIT, STEP = "instantiated", "initialization mode", "step mode (stepComplete)"
FAILED, TERMINATED = "stepFailed (after Discard)", "terminated"
GET = frozenset({INIT, STEP, FAILED, TERMINATED})
SET = frozenset({INSTANTIATED, INIT, STEP})
ANY = frozenset({INSTANTIATED, INIT, STEP, FAILED, TERMINATED})


def entry_points(prefix, types, state_word):
    """Python entry point -> (FMI function, states where the standard allows it), for the
    version whose functions start with ``prefix`` (fmi2, fmi3), whose get_/set_ entry points
    are named by the keys of ``types`` and whose state functions say ``state_word`` (FMUstate
    in FMI 2.0, FMUState in FMI 3.0). FMI 2.0's fmi2SetupExperiment is its own entry point;
    FMI 3.0 passes the experiment to fmi3EnterInitializationMode, reads start values in
    Instantiated, and stays in Step Mode after a discarded step (FMI 3.0.2, 2.2.3 and 2.3.2; as
    guard/fmi3_guard.c), so it has no stepFailed state."""
    fmi3 = prefix == "fmi3"
    calls = {
        "enter_initialization_mode": (f"{prefix}EnterInitializationMode", {INSTANTIATED}),
        "exit_initialization_mode": (f"{prefix}ExitInitializationMode", {INIT}),
        "terminate": (f"{prefix}Terminate", {STEP} if fmi3 else {STEP, FAILED}),
        "do_step": (f"{prefix}DoStep", {STEP}),
        "_get_fmu_state": (f"{prefix}Get{state_word}", ANY),
        "_set_fmu_state": (f"{prefix}Set{state_word}", ANY),
    }
    if not fmi3:
        calls["setup_experiment"] = ("fmi2SetupExperiment", {INSTANTIATED})
    for t, fmi_name in types.items():
        calls[f"get_{t}"] = (f"{prefix}Get{fmi_name}", GET | {INSTANTIATED} if fmi3 else GET)
        calls[f"set_{t}"] = (f"{prefix}Set{fmi_name}", SET)
    return calls


NEXT = {"enter_initialization_mode": INIT, "exit_initialization_mode": STEP, "terminate": TERMINATED}
PHASE_KEY = "__phase__"  # the state an FMU state was taken in (restored with it, as the guard does)


class Rules:
    """The guard's checks for one instance, applied around its entry points."""

    def __init__(self, model):
        self.model = model
        self.state = INSTANTIATED

    def install(self):
        """Wrap the instance's entry points (instance attributes: the guarded path is untouched)."""
        m = self.model
        for name in m.CALLS:
            setattr(m, name, self._wrap(name, getattr(m, name)))

    def refuse(self, message):
        self.model.error(message)  # logs, and raises Refused (no guard)
        raise Refused(message)  # (error() raises already; never return normally)

    def _wrap(self, name, method):
        fn, allowed = self.model.CALLS[name]

        def wrapper(*args):
            if self.state not in allowed:
                self.refuse(f"{fn} is not allowed in state {self.state}")
            if name.startswith(("get_", "set_")):
                self._check_vars(fn, name, args)
            elif name == "setup_experiment":
                self._check_experiment(fn, *args)
            elif name == "_set_fmu_state":
                return self._set_state(fn, method, args[0])
            result = method(*args)
            if name == "do_step":
                self.state = STEP if result else self.model.DISCARDED
            elif name == self.model.REAL_GET:
                self._check_nan(fn, args[0], result)
            elif name == "_get_fmu_state" and isinstance(result, dict):
                result[PHASE_KEY] = self.state
            self.state = NEXT.get(name, self.state)
            return result

        return wrapper

    def _check_experiment(self, fn, start, stop, tolerance):
        if (
            not (isinstance(start, float) and math.isfinite(start))
            or (stop is not None and not stop >= start)
            or not tolerance_ok(tolerance)
        ):
            self.refuse(
                f"{fn}: start {start!r}, stop {stop!r}, tolerance {tolerance!r}: need a finite start, "
                "stop >= start, 0 < tolerance < 1"
            )

    def _check_vars(self, fn, name, args):
        m = self.model
        setting = name.startswith("set_")
        want = self.model.TYPES[name.split("_", 1)[1]]
        for i, vr in enumerate(args[0]):
            var = m.vars.get(vr)
            if var is None:
                self.refuse(f"{fn}: value reference {vr} is unknown")
            if type(var) is not want:
                self.refuse(f"{fn}: value reference {vr} ({var.name}) is of type {type(var).__name__}")
            if setting:
                self._check_set(fn, vr, var, args[1][i])

    def _check_set(self, fn, vr, var, value):
        causality = var.causality.name
        variability = var.variability.name if var.variability is not None else "continuous"
        initial = (
            var.initial.name
            if var.initial is not None
            else default_initial(causality, getattr(var, "start", None) is not None)
        )
        rule = SET_RULES[set_rule(causality, variability, initial, self.state == STEP)]
        if rule:
            self.refuse(f"{fn}: value reference {vr} ({var.name}) is {rule} (state {self.state})")
        problem = outside_range(var.name, value, self.model._meta.get(var.name, (None, None)))
        if problem:
            self.refuse(f"{fn}: {problem} (value reference {vr})")

    def _check_nan(self, fn, vrs, values):
        for vr, value in zip(vrs, values):
            if value != value:
                last = self.model._last_error
                self.refuse(
                    f"{fn}: {self.model.vars[vr].name} is NaN" + (f"; the model's last error: {last}" if last else "")
                )

    def _set_state(self, fn, method, state):
        phase = state.get(PHASE_KEY) if isinstance(state, dict) else None
        if phase not in ANY:
            self.refuse(
                f"{fn}: not an FMU state of this FMU taken without the guard "
                f"(state {phase!r}); the instance is unchanged"
            )
        method({k: v for k, v in state.items() if k != PHASE_KEY})
        self.state = phase
