"""Reactor.fmu: the isothermal CSTR (paper, eq. 1) as a co-simulation model (FMI 2.0 and 3.0).

The equations come from the bundled copy of ``fmu_src/cstr_sfl`` (plant.py); this class
only declares variables and integrates over each communication step.
"""

from cstr_sfl.parameters import PlantParameters
from cstr_sfl.plant import plant_rhs, reactor_integrator
from .fmi_support import FmiModel, InputError, flag, nonnegative_number, require_finite, tolerance


RTOL = 1e-10  # the default of the internal integrator's relative tolerance (co-simulation)


class Reactor(FmiModel):
    description = (
        "Isothermal CSTR, w1' = a*w1 + u, w2' = Da1*w1 - w2 - Da2*w2^2, "
        "a = 1 - Da1 (paper form) or -(1 + Da1) (mass-balance form)"
    )
    experiment = dict(start_time=0.0, stop_time=10.0, step_size=0.001, tolerance=1e-10)
    output_dependencies = {"w1": (), "w2": (), "der(w1)": ("u", "w1"), "der(w2)": ("w1", "w2")}
    initial_dependencies = {
        "w1": ("w1_0",),
        "w2": ("w2_0",),
        "der(w1)": ("u", "w1_0", "Da1", "model_form"),
        "der(w2)": ("w1_0", "w2_0", "Da1", "Da2"),
    }
    # the integrator's next trial step (0: none yet), initialization done, the experiment's
    # tolerance (the setup of the integration is derived from these and the variables)
    extra_state = {"_h_next": nonnegative_number, "_initialized": flag, "_tolerance": tolerance}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.parameter("Da1", 1.0, "Damkoehler number of the first reaction, k1*V/F (> 0)")
        self.parameter("Da2", 1.0, "Damkoehler number of the second reaction, k2*V*C_P0/F (>= 0)")
        self.parameter(
            "model_form",
            0,
            "0 = paper form a = 1 - Da1, 1 = mass-balance form a = -(1 + Da1)",
            integer=True,
            min_=0,
            max_=1,
        )
        self.parameter("w1_0", 0.1, "initial value of w1")
        self.parameter("w2_0", 0.1, "initial value of w2")
        self.parameter(
            "rtol",
            RTOL,
            "relative tolerance of the internal Dormand-Prince 5(4) "
            "integrator (co-simulation); a tighter tolerance from the host (fmi2SetupExperiment, "
            "fmi3EnterInitializationMode) wins, a looser one is ignored; in Model Exchange the host's "
            "solver integrates and rtol must keep its default",
            min_=0.0,
        )
        self.input("u", 0.0, "manipulated input (normalized feed), held over each step")
        self.w1 = self.w1_0
        self.w2 = self.w2_0
        self.output("w1", "normalized concentration of species P, C_P/C_P0")
        self.output("w2", "normalized concentration of species Q, C_Q/C_P0")
        self.derivative("w1", "dw1/dt = a*w1 + u (Model Exchange)")
        self.derivative("w2", "dw2/dt = Da1*w1 - w2 - Da2*w2^2 (Model Exchange)")
        self._h_next = 0.0
        self._initialized = False
        self._integrate = reactor_integrator()  # DP45 with the plant's EQUATIONS inlined
        self._setup = None
        self._problem = ""

    def parameters_changed(self, name):
        # before initialization ends, the outputs follow the initial-state parameters
        if not self._initialized:
            self.w1, self.w2 = self.w1_0, self.w2_0

    # what the integration's setup is derived from (the attributes _configure reads)
    SETUP_FROM = ("Da1", "Da2", "model_form", "w1_0", "w2_0", "rtol", "_tolerance")

    @staticmethod
    def _configure(p):
        """The integration's setup (Da1, Da2, a, rtol) from the parameters and the experiment's
        tolerance of ``p`` (the instance, or a state's view of it); ValueError names what is
        refused."""
        plant = PlantParameters(p.Da1, p.Da2, p.model_form)
        for name in ("w1_0", "w2_0"):
            require_finite(name, getattr(p, name))
        rtol = p.rtol
        if not (rtol > 0.0 and rtol < 1.0):
            raise InputError(f"rtol = {rtol!r} must be in (0, 1)")
        host = p._tolerance
        if host is not None:
            # the tighter of the two: a host's default (OMSimulator passes 1e-4) never loosens
            # the accuracy our rtol asks for, a host asking for more accuracy gets it
            if not host > 0.0:
                raise InputError(f"the experiment's tolerance = {host!r} must be > 0")
            rtol = min(rtol, host)
        return plant.Da1, plant.Da2, plant.a, rtol

    def exit_initialization_mode(self):
        self.w1, self.w2 = self.w1_0, self.w2_0
        self._initialized = True
        try:
            if self.model_exchange and self.rtol != RTOL:
                raise InputError(
                    f"rtol = {self.rtol!r} is not applied in Model Exchange (the host's solver integrates): "
                    f"leave it at {RTOL!r}, or run the FMU as co-simulation"
                )
            self._setup = self.checked(self, self._configure, self.SETUP_FROM)
            self._problem = ""
        except ValueError as exc:
            self._setup = None
            self._problem = str(exc)
            self.error(self._problem)

    def check_state(self, view):
        """The setup, as exit_initialization_mode makes it (None before initialization)."""
        super().check_state(view)
        return self.checked(view, self._configure, self.SETUP_FROM) if view._initialized else None

    def state_restored(self, setup):
        self._setup = setup
        self._problem = ""

    def derivatives(self):
        """(w1', w2') at the current states and input (Model Exchange); the setup as
        exit_initialization_mode makes it (in Initialization Mode: of the parameters now)."""
        Da1, Da2, a, _ = self._setup or self.checked(self, self._configure, self.SETUP_FROM)
        u = self.u
        if u - u != 0.0:  # NaN or infinite
            require_finite("u", u)
        return plant_rhs(self.w1, self.w2, u, Da1, Da2, a)

    def _step(self, t, h):
        if self._setup is None:
            raise InputError(self._problem or "not initialized")
        Da1, Da2, a, rtol = self._setup
        u = self.u
        if u - u != 0.0:  # NaN or infinite
            require_finite("u", u)
        y, h_next, _, _ = self._integrate(
            t, self.w1, self.w2, t + h, rtol, rtol * 1e-2, self._h_next or h, u, Da1, Da2, a
        )
        # commit only after success: a failed step leaves the state as it was
        self.w1, self.w2 = y
        self._h_next = h_next
