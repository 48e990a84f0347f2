"""Reference.fmu: w2d(t), w2d'(t), w2d''(t) from fmu_src/cstr_sfl/trajectories.py."""

from cstr_sfl.trajectories import make_reference
from .fmi_support import FmiModel, InputError, finite_number

KIND_PARAMETERS = {
    0: lambda s: {"value": s.w2d_start},
    1: lambda s: {"r0": s.w2d_start, "r1": s.w2d_end, "t_step": s.t_start},
    2: lambda s: {"r0": s.w2d_start, "r1": s.w2d_end, "t0": s.t_start, "T": s.duration},
}
PARAMETERS = ("kind", "w2d_start", "w2d_end", "t_start", "duration")
# the trajectory's argument names -> this FMU's parameter names
FMU_NAMES = {
    "value": "w2d_start",
    "r0": "w2d_start",
    "r1": "w2d_end",
    "t_step": "t_start",
    "t0": "t_start",
    "T": "duration",
}


class Reference(FmiModel):
    description = "Reference trajectory for w2: constant, step at t_start, or quintic C2 transition"
    experiment = dict(start_time=0.0, stop_time=10.0, step_size=0.001)
    output_dependencies = {"w2d": (), "w2d_der": (), "w2d_der2": ()}
    initial_dependencies = dict.fromkeys(output_dependencies, PARAMETERS)
    extra_state = {"time": finite_number}  # the time the outputs are of (a variable in FMI 3.0)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.parameter(
            "kind",
            0,
            "0 = constant w2d_start, 1 = step from w2d_start to w2d_end at "
            "t_start, 2 = quintic transition over [t_start, t_start + duration]",
            integer=True,
            min_=0,
            max_=2,
        )
        self.parameter("w2d_start", 0.0, "initial (or constant) value of w2d")
        self.parameter("w2d_end", 1.0, "final value of w2d (step and smooth)")
        self.parameter("t_start", 1.0, "time of the step / start of the transition")
        self.parameter("duration", 2.0, "duration of the smooth transition (> 0)", min_=0.0)
        self.time = 0.0
        self._ref = None
        self._problem = ""
        self.output("w2d", "reference for w2", getter=lambda: self._value(0))
        self.output("w2d_der", "first time derivative of w2d", getter=lambda: self._value(1))
        self.output("w2d_der2", "second time derivative of w2d", getter=lambda: self._value(2))

    def parameters_changed(self, name):
        self._ref = None

    def reference(self):
        if self._ref is None:
            self._ref = self._make(self)
        return self._ref

    @staticmethod
    def _make(p):
        """The trajectory of the parameters of ``p`` (the instance, or a state's view of it);
        InputError names the FMU's parameter at fault."""
        kind = p.kind
        if kind not in KIND_PARAMETERS:
            raise InputError(f"kind = {kind!r} must be 0 (constant), 1 (step) or 2 (smooth)")
        try:
            return make_reference(kind, **KIND_PARAMETERS[kind](p))
        except ValueError as exc:  # name the FMU's parameter, not the law's
            name = getattr(exc, "name", None)
            if name in FMU_NAMES:
                raise InputError(f"{FMU_NAMES[name]} = {exc.value!r}: must be {exc.valid}") from None
            raise

    def check_state(self, view):
        """Its trajectory, built as exit_initialization_mode builds it (a Reference has no
        other state than its parameters and the time)."""
        super().check_state(view)
        return self._make(view)

    def state_restored(self, ref):
        self._ref = ref
        self._problem = ""

    def _value(self, i):
        try:
            return self.reference()(self.time)[i]
        except ValueError as exc:
            if str(exc) != self._problem:
                self._problem = str(exc)
                self.error(f"reference is undefined: {exc}")
            return float("nan")

    def setup_experiment(self, start_time, stop_time, tolerance):
        super().setup_experiment(start_time, stop_time, tolerance)
        self.time = start_time

    def exit_initialization_mode(self):
        try:
            self.reference()
        except ValueError as exc:
            self.error(str(exc))

    def _step(self, t, h):
        self.reference()
        self.time = t + h
