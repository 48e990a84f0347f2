"""Controller.fmu and LinearController.fmu: their shared ports, parameters, state and checks
(ControllerBase), the exact feedback-linearization law (Controller) and the linear comparison
design (LinearController), from fmu_src/cstr_sfl/control_law.py.

``u`` is a direct feedthrough computed from the current inputs whenever it is read, so
it is right during initialization; the integral state z advances in do_step.
"""

import math

from cstr_sfl.control_law import coordinates, exact_control, linear_control, linear_gains
from cstr_sfl.parameters import ControllerParameters, PlantParameters
from cstr_sfl.plant import steady_state
from cstr_sfl.validate import limit
from .fmi_support import FmiModel, InputError, flag, require_finite

INPUTS = ("w1", "w2", "w2d", "w2d_der", "w2d_der2")
PARAMETERS = ("Da1", "Da2", "model_form", "k1", "k2", "k0", "limit_u", "u_min", "u_max")
# "no limit" is limit_u = 0 (the default), not a bound: the bounds' defaults are ordinary
# finite numbers, so that no host reads +-inf (OMSimulator logs an error for each) and none
# writes the 309 digits of the largest double with %f on every row; with limit_u = 1 u is
# clamped to [u_min, u_max] (+-inf: no limit on that side)
U_MIN, U_MAX = -1000.0, 1000.0


class _Config:
    """Validated controller configuration, plain floats."""

    __slots__ = ("Da1", "Da2", "a", "k1", "k2", "k0", "u_min", "u_max")

    def __init__(self, p):
        m = p.model
        self.Da1, self.Da2, self.a = m.Da1, m.Da2, m.a
        self.k1, self.k2, self.k0, self.u_min, self.u_max = p.k1, p.k2, p.k0, p.u_min, p.u_max


class ControllerBase(FmiModel):
    output_dependencies = {
        "u": INPUTS,
        "e2": ("w2", "w2d"),
        "v2": ("w1", "w2", "w2d_der"),
        "der(z)": ("w2", "w2d"),
    }
    initial_dependencies = {
        "u": INPUTS + PARAMETERS + ("z_0",),
        "e2": ("w2", "w2d"),
        "v2": ("w1", "w2", "w2d_der", "Da1", "Da2"),
        "der(z)": ("w2", "w2d"),
    }
    extra_state = {"_initialized": flag}  # z, the integral state, is a variable

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._config = None
        self._problem = ""
        self.parameter("Da1", 1.0, "controller's model: Damkoehler number Da1 (> 0)")
        self.parameter("Da2", 1.0, "controller's model: Damkoehler number Da2 (>= 0)")
        self.parameter(
            "model_form",
            0,
            "controller's model: 0 = paper form a = 1 - Da1, 1 = mass-balance form a = -(1 + Da1)",
            integer=True,
            min_=0,
            max_=1,
        )
        self.parameter("k1", -2.0, "gain on v1 = e2 (closed loop s^2 - k2*s - k1 must be Hurwitz)")
        self.parameter("k2", -3.0, "gain on v2 = e2'")
        self.parameter("k0", 0.0, "integral gain on z (0 = off; else s^3 - k2*s^2 - k1*s - k0 must be Hurwitz)")
        self.parameter(
            "limit_u",
            0,
            "1 = clamp u to [u_min, u_max], 0 = no limit (default; then u_min and u_max must keep their defaults)",
            integer=True,
            min_=0,
            max_=1,
        )
        self.parameter("u_min", U_MIN, "lower limit of u, with limit_u = 1 (-inf: none)")
        self.parameter("u_max", U_MAX, "upper limit of u, with limit_u = 1 (inf: none)")
        self.parameter("z_0", 0.0, "initial value of the integral state z")
        self.input("w1", 0.0, "measured w1")
        self.input("w2", 0.0, "measured w2")
        self.input("w2d", 0.0, "reference for w2")
        self.input("w2d_der", 0.0, "first time derivative of the reference")
        self.input("w2d_der2", 0.0, "second time derivative of the reference")
        self.output("u", "manipulated input, direct feedthrough of the current inputs", getter=self._u)
        self.output("e2", "tracking error e2 = w2 - w2d", getter=lambda: self.w2 - self.w2d)
        self.output(
            "v2", "linearizing coordinate v2 = Da1*w1 - w2 - Da2*w2^2 - w2d' (controller's model)", getter=self._v2
        )
        self.local("z", 0.0, "integral of e2 (co-simulation: forward Euler over each communication step)")
        self.derivative("z", "dz/dt = w2 - w2d (Model Exchange)")
        self._initialized = False

    def parameters_changed(self, name):
        self._config = None
        if name == "z_0" and not self._initialized:
            self.z = self.z_0

    def config(self):
        """The validated configuration; raises ValueError naming the bad parameter."""
        if self._config is None:
            self._config = self._configure(self)
        return self._config

    @classmethod
    def _configure(cls, p):
        """The validated configuration of ``p`` (the instance, or a state's view of it): the
        ranges, the Hurwitz rule, the limits."""
        model = PlantParameters(p.Da1, p.Da2, p.model_form)
        return _Config(ControllerParameters(model, p.k1, p.k2, p.k0, *cls._limits(p)))

    @staticmethod
    def _limits(p):
        """``(u_min, u_max)`` as the law applies them: the bounds with limit_u = 1, none with
        limit_u = 0, where a bound set to anything but its default or its infinite side would
        not be applied, so it is refused by name."""
        if p.limit_u not in (0, 1) or isinstance(p.limit_u, bool):
            raise InputError(f"limit_u = {p.limit_u!r} must be 0 (no limit) or 1 (clamp u to [u_min, u_max])")
        if p.limit_u == 1:
            return p.u_min, p.u_max
        for name, default, none in (("u_min", U_MIN, -math.inf), ("u_max", U_MAX, math.inf)):
            value = limit(name, getattr(p, name))
            if value != default and value != none:
                raise InputError(
                    f"{name} = {value!r} is not applied: limit_u = 0 (no limit); set "
                    f"limit_u = 1 to clamp u to [u_min, u_max]"
                )
        return -math.inf, math.inf

    # what the configuration and the checks of initialization read
    CONFIG_FROM = PARAMETERS + ("z_0",)

    @classmethod
    def _initial_checks(cls, p):
        """What exit_initialization_mode checks, of ``p`` (the instance or a state's view)."""
        require_finite("z_0", p.z_0)
        return cls._configure(p)

    def compute_u(self, config):
        raise NotImplementedError

    def _u(self):
        try:
            return self.compute_u(self._config or self.config())
        except ValueError as exc:
            if str(exc) != self._problem:
                self._problem = str(exc)
                self.error(f"u is undefined: {exc}")
            return math.nan

    def _v2(self):
        try:
            c = self.config()
        except ValueError:
            return math.nan
        return coordinates(self.w1, self.w2, self.w2d, self.w2d_der, c.Da1, c.Da2)[1]

    def exit_initialization_mode(self):
        self._initialized = True
        try:
            self._config = self.checked(self, self._initial_checks, self.CONFIG_FROM)
        except ValueError as exc:
            self._problem = str(exc)
            self.error(str(exc))

    def check_state(self, view):
        """The configuration, as exit_initialization_mode checks it (None before)."""
        super().check_state(view)
        return self.checked(view, self._initial_checks, self.CONFIG_FROM) if view._initialized else None

    def state_restored(self, config):
        self._config = config  # None: made (and checked) when first needed
        self._problem = ""

    def derivatives(self):
        """(z',) = (w2 - w2d,) at the current inputs (Model Exchange)."""
        w2, w2d = self.w2, self.w2d
        for name in ("w2", "w2d"):
            require_finite(name, getattr(self, name))
        return (w2 - w2d,)

    def _step(self, t, h):
        if self._config is None:
            self.config()
        w2, w2d = self.w2, self.w2d
        total = self.w1 + w2 + w2d + self.w2d_der + self.w2d_der2
        if total - total != 0.0:  # some input is NaN or infinite: name it
            for name in INPUTS:
                require_finite(name, getattr(self, name))
        z = self.z + h * (w2 - w2d)
        if not math.isfinite(z):
            raise InputError(f"integral state z = {z!r} is not finite")
        self.z = z


class Controller(ControllerBase):
    description = (
        "Exact state-feedback linearization of the CSTR: "
        "u = (-f_v + k1*v1 + k2*v2 + k0*z)/Da1, z' = w2 - w2d (errata of the paper fixed)"
    )
    experiment = dict(start_time=0.0, stop_time=10.0, step_size=0.001, tolerance=1e-10)

    def compute_u(self, c):
        return exact_control(
            self.w1,
            self.w2,
            self.w2d,
            self.w2d_der,
            self.w2d_der2,
            self.z,
            c.Da1,
            c.Da2,
            c.a,
            c.k1,
            c.k2,
            c.k0,
            c.u_min,
            c.u_max,
        )


class LinearController(ControllerBase):
    description = (
        "Linear state feedback u = u_ss - K1*(w1 - w1d) - K2*(w2 - w2d) - K3*z designed on "
        "the Jacobian linearization of the CSTR at w2d, poles of s^2 - k2*s - k1 "
        "(s^3 - k2*s^2 - k1*s - k0 with integral action)"
    )
    experiment = dict(start_time=0.0, stop_time=10.0, step_size=0.001, tolerance=1e-10)

    output_dependencies = dict(ControllerBase.output_dependencies, u=("w1", "w2", "w2d"))
    initial_dependencies = dict(ControllerBase.initial_dependencies, u=("w1", "w2", "w2d") + PARAMETERS + ("z_0",))

    def compute_u(self, c):
        r = self.w2d
        w1d, u_ss = steady_state(r, c.Da1, c.Da2, c.a)
        gains = linear_gains(r, c.Da1, c.Da2, c.a, c.k1, c.k2, c.k0)
        return linear_control(self.w1, self.w2, r, self.z, gains, w1d, u_ss, c.u_min, c.u_max)
